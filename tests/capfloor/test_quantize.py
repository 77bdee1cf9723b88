"""capfloor.deploy.quantize and minerva_models.onnx_quantize: an int8 export calibrated on real demos.

The demos are recorded by the tabletop expert in its simulator (two tasks, two episodes each) and
written by lerobot's writer; the tiny L1 policy gets random non-zero weights (as in test_export), so
that its actions depend on the frames and the state and a constant cannot pass for parity. ONNX
Runtime runs both exports for real.
"""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch
from _tasksets import QUANTIZE_TASKS
from test_export import TINY, _policy

from capfloor.common.errors import CapfloorError
from capfloor.deploy.onnx import export
from capfloor.deploy.quantize import export_onnx_int8
from minerva_models import make_executor, save_checkpoint
from minerva_models.onnx_policy import MANIFEST, OnnxPolicy

TASKSET = "_tasksets:two_tabletop_tasks"
CALIB_WINDOWS = 64
STEPS = 200


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """(demo data, its root) of the two tabletop tasks, two expert episodes each."""
    from capfloor.data import load_demos
    from capfloor.demos import record_demos
    from capfloor.tasksets import get_taskset

    root = tmp_path_factory.mktemp("demos") / "demos"
    ts = get_taskset(TASKSET)
    record_demos(ts, root, episodes_per_task=2, progress=False)
    return load_demos(root, ts, ts.resolution, progress=False), root


def _checkpoint(demos, root, head: str, outlier: str | None = None, **overrides):
    """A tiny policy of ``head`` normalised on the demos, saved as `capfloor train` would.

    ``outlier``: a Linear layer whose first weight is set to :data:`OUTLIER` times its largest, so that
    the per-tensor int8 scale rounds the layer's other weights to zero."""
    from capfloor.tasksets import get_taskset
    from capfloor.train import default_image_sizes

    data, demo_root = demos
    ts = get_taskset(TASKSET)
    image_size, crop_size = default_image_sizes(ts.resolution)
    policy = _policy(head, n_tasks=len(ts.tasks), image_size=image_size, crop_size=crop_size, **overrides)
    policy.set_normalization(data.stats)
    if outlier is not None:
        with torch.no_grad():
            weight = dict(policy.named_modules())[outlier].weight
            weight[0, 0] = OUTLIER * weight.abs().max()
    extra = {"tasks": TASKSET, "dataset": str(demo_root), "data_resolution": ts.resolution}
    task_map = {t.task_id: t.instruction for t in ts.tasks}
    return save_checkpoint(root / "ck", policy, task_map=task_map, extra=extra)


@pytest.fixture(scope="module")
def int8_export(demos, tmp_path_factory):
    """(demo data, fp32 export dir, int8 export dir, checkpoint dir) of a tiny L1 policy."""
    root = tmp_path_factory.mktemp("quantize")
    ckpt = _checkpoint(demos, root, "l1")
    fp32 = export(ckpt, "onnx", root / "fp32")
    int8 = export_onnx_int8(ckpt, root / "int8", calib_frames=CALIB_WINDOWS)
    return demos[0], fp32, int8, ckpt


# The last channel-MLP of the L1 head: every op after it (residual, AdaLN, the output layer) is fp32, so
# the int8 error its ruined scale adds is undone by keeping this one layer fp32.
OUTLIER_LAYER = "head.net.blocks.1.mlp.2"
OUTLIER = 200.0


@pytest.fixture(scope="module")
def outlier_int8(demos, tmp_path_factory):
    """The int8 export dir of the tiny L1 policy with an outlier weight in :data:`OUTLIER_LAYER`."""
    root = tmp_path_factory.mktemp("quantize_outlier")
    ckpt = _checkpoint(demos, root, "l1", outlier=OUTLIER_LAYER)
    return export_onnx_int8(ckpt, root / "int8", calib_frames=CALIB_WINDOWS)


# The flow policy: the deployed 10 Euler steps, and a CNN wide enough (42k vision parameters) that its
# weights, not the graphs' structure, fill the export: at TINY's widths the int8 files are larger than
# the fp32 ones (the QDQ nodes outweigh 15k parameters' saving), as no real floor's are.
FLOW = dict(flow_steps=10, cnn_widths=(16, 32, 64, 128))


@pytest.fixture(scope="module")
def flow_int8(demos, tmp_path_factory):
    """(demo data, fp32 export dir, int8 export dir, checkpoint dir) of a tiny flow policy."""
    from capfloor.deploy.quantize import calibration_from_demos
    from minerva_models.onnx_quantize import quantize_export

    root = tmp_path_factory.mktemp("quantize_flow")
    ckpt = _checkpoint(demos, root, "flow", **FLOW)
    fp32 = export(ckpt, "onnx", root / "fp32")
    int8 = quantize_export(fp32, root / "int8", calibration_from_demos(ckpt, None, CALIB_WINDOWS))
    return demos[0], fp32, int8, ckpt


def test_manifest_records_the_calibration_and_what_stays_fp32(int8_export):
    data, _, int8, _ = int8_export
    quant = json.loads((int8 / MANIFEST).read_text())["quantization"]
    assert quant["precision"] == "int8" and quant["format"] == "QDQ"
    assert quant["calibration"]["windows"] == CALIB_WINDOWS
    assert quant["calibration"]["frames"] == CALIB_WINDOWS * TINY.get("n_obs_steps", 2)
    assert quant["calibration"]["tasks"] == len(QUANTIZE_TASKS)
    assert quant["calibration"]["source"] == str(data.root)
    chunk_fp32 = quant["graphs"]["chunk"]["fp32_nodes"]
    measured = quant["graphs"]["chunk"]["sensitivity"]
    assert 1 <= len(chunk_fp32) <= 4  # the L1 head's output layer and at most 3 sensitive ones
    # Whether a layer of this random tiny policy passes the 20% bar depends on the CPU and the demos'
    # ranges (none did on a Zen 5 host with a fresh install of 2026-12-25): the test below with the
    # planted outlier checks the measurement on a layer that must pass it.
    assert set(measured["kept"]) <= set(chunk_fp32)
    assert measured["error_kept"] <= measured["error_int8"] * (1 + 1e-6)
    chunk = onnx.load(str(int8 / "chunk.onnx"))
    kept = [n for n in chunk.graph.node if n.name in chunk_fp32]
    assert len(kept) == len(chunk_fp32) and all(n.op_type in ("MatMul", "Gemm") for n in kept)
    for graph in ("encode.onnx", "encode_task.onnx", "chunk.onnx"):  # really quantized
        ops = {n.op_type for n in onnx.load(str(int8 / graph)).graph.node}
        assert {"QuantizeLinear", "DequantizeLinear"} <= ops, graph
    tables = np.load(int8 / "encode_task.npz")
    assert any(tables[n].dtype == np.int8 for n in tables.files)  # the per-task int8 depthwise weights


def test_a_layer_whose_int8_scale_is_ruined_is_measured_and_kept_fp32(outlier_int8):
    """The sensitivity measurement finds the layer that carries the int8 error: the planted outlier
    makes the per-tensor scale round the rest of :data:`OUTLIER_LAYER` to zero (measured: mean error
    0.143 all-int8 but the output layer, 0.021 with the planted layer fp32 too)."""
    quant = json.loads((outlier_int8 / MANIFEST).read_text())["quantization"]
    measured = quant["graphs"]["chunk"]["sensitivity"]
    assert measured["error_kept"] < 0.5 * measured["error_int8"], measured
    chunk = onnx.load(str(outlier_int8 / "chunk.onnx"))
    weights = {init.name: onnx.numpy_helper.to_array(init) for init in chunk.graph.initializer}
    planted = [
        n.name
        for n in chunk.graph.node
        if n.op_type in ("MatMul", "Gemm")
        and any(
            i in weights
            and weights[i].dtype == np.float32
            and weights[i].ravel().size > 1
            and np.abs(weights[i]).max() > 10
            for i in n.input
        )
    ]
    # the layer with the outlier (the only fp32 weight above 10) is the one measured and kept
    assert planted == measured["kept"], (planted, measured)


def _demo_observations(data, views, steps: int, episode_row: int):
    """The demo's own frames and states from ``episode_row`` on, as the camera would give them."""
    end = int(data.episode_end[episode_row])
    for i in range(steps):
        r = min(episode_row + i, end - 1)
        obs = {f"observation.images.{v}": data.frames[r, j].transpose(1, 2, 0) for j, v in enumerate(views)}
        obs["observation.state"] = data.state[r]
        yield obs


def test_int8_actions_stay_within_tolerance_of_fp32_over_200_steps(int8_export):
    """Open loop over a demo's frames, temporal ensembling, every task.

    Tolerance, in the normalised action space ([-1, 1] spans each dimension's demo range): the mean
    absolute difference at most 0.03 and the largest at most 0.15. Reason: uint8 activations at MinMax
    ranges cut each quantized layer's input into 255 steps; through the encoder's ~26 quantized convs
    and the head's matmuls the rounding adds to a few percent of the range (measured here: see the
    asserts' messages), while the fp32 actions move by several tenths across a demo, so a broken
    graph (or a constant) exceeds it."""
    data, fp32, int8, _ = int8_export
    a, b = OnnxPolicy(fp32), OnnxPolicy(int8)
    cfg = a.config
    span = (a._action_max - a._action_min).clamp_min(1e-6).numpy()
    diffs, moves = [], []
    for task in range(cfg.n_tasks):
        start = int(np.flatnonzero(data.task_id == task)[0])
        ex_a = make_executor("temporal_ensembling", a, seed=0)
        ex_b = make_executor("temporal_ensembling", b, seed=0)
        ex_a.reset(task)
        ex_b.reset(task)
        acts_a, acts_b = [], []
        for obs in _demo_observations(data, cfg.views, STEPS, start):
            acts_a.append(ex_a.act(obs))
            acts_b.append(ex_b.act(obs))
        acts_a, acts_b = np.stack(acts_a) * 2 / span, np.stack(acts_b) * 2 / span  # normalised units
        assert acts_a.shape == (STEPS, cfg.action_dim)
        diffs.append(np.abs(acts_a - acts_b))
        moves.append(acts_a.max(0) - acts_a.min(0))
    diff = np.concatenate(diffs)
    assert diff.max() > 0  # int8 arithmetic, not the fp32 graphs again
    assert np.median(np.concatenate(moves)) > 5 * diff.mean(), "the actions barely move: a weak test"
    assert diff.mean() <= 0.03, f"mean |int8 - fp32| = {diff.mean():.4f}"
    assert diff.max() <= 0.15, f"max |int8 - fp32| = {diff.max():.4f}"


def _open_loop(data, fp32, int8, steps: int, seeds=(0, 0), **executor):
    """|int8 - fp32| and the fp32 actions' range per dimension, in normalised units ([-1, 1] spans
    each dimension's demo range), over ``steps`` open-loop steps of each task's first demo; ``seeds``:
    each executor's (the flow noise)."""
    a, b = OnnxPolicy(fp32), OnnxPolicy(int8)
    cfg = a.config
    span = (a._action_max - a._action_min).clamp_min(1e-6).numpy()
    diffs, moves = [], []
    for task in range(cfg.n_tasks):
        start = int(np.flatnonzero(data.task_id == task)[0])
        ex_a = make_executor("temporal_ensembling", a, seed=seeds[0], **executor)
        ex_b = make_executor("temporal_ensembling", b, seed=seeds[1], **executor)
        ex_a.reset(task)
        ex_b.reset(task)
        acts_a, acts_b = [], []
        for obs in _demo_observations(data, cfg.views, steps, start):
            acts_a.append(ex_a.act(obs))
            acts_b.append(ex_b.act(obs))
        acts_a, acts_b = np.stack(acts_a) * 2 / span, np.stack(acts_b) * 2 / span
        assert acts_a.shape == (steps, cfg.action_dim)
        diffs.append(np.abs(acts_a - acts_b))
        moves.append(acts_a.max(0) - acts_a.min(0))
    return np.concatenate(diffs), np.concatenate(moves)


def test_flow_int8_actions_stay_within_tolerance_of_fp32_over_200_steps(flow_int8):
    """The flow head, open loop over a demo's frames, temporal ensembling, every task.

    Both executors are seeded alike, so each replan starts its 10 Euler steps from the same noise
    (OnnxPolicy draws it with torch from the executor's generator, as FlowHead does): the difference
    is the int8 arithmetic alone, at the model's temperature (the deployed sampling) and at
    temperature 0 (from x = 0, the noise left out).

    Tolerance, in normalised units as in the L1 test: mean |int8 - fp32| at most 0.06, largest at
    most 0.3, twice the L1 head's 0.03 / 0.15. Why twice: the L1 head runs its int8 MLP once per
    chunk; the flow head runs its velocity MLP 10 times, each on an x that carries the earlier steps'
    int8 error, and the Euler steps x += 0.1 v sum them. Per-step errors of one evaluation's size e
    that were independent add to about sqrt(10) x 0.1 x e = 0.3 e, fully correlated ones to e; an
    error in x also grows through the later steps by the velocity's Lipschitz constant x dt each. So
    the chunk's error is about one velocity evaluation's (an MLP like the L1 head, behind the time
    embedding and AdaLN) times that growth, and the factor 2 is its headroom. Measured here: mean 0.020
    / max 0.150 at the model's temperature, 0.037 / 0.105 at temperature 0 (the asserts' messages give
    the values). The same noise is what makes it the int8 error: fp32 against itself on another seed
    differs by 0.50 on average, and the fp32 actions move by several tenths across a demo."""
    data, fp32, int8, _ = flow_int8
    for temperature in (None, 0.0):
        diff, moves = _open_loop(data, fp32, int8, STEPS, temperature=temperature)
        assert diff.max() > 0, temperature  # int8 arithmetic, not the fp32 graphs again
        assert np.median(moves) > 5 * diff.mean(), (temperature, "the actions barely move: a weak test")
        assert diff.mean() <= 0.06, f"temperature {temperature}: mean |int8 - fp32| = {diff.mean():.4f}"
        assert diff.max() <= 0.3, f"temperature {temperature}: max |int8 - fp32| = {diff.max():.4f}"
    # the same noise is what makes it the int8 error: fp32 against itself on other noise fails it
    other, _ = _open_loop(data, fp32, fp32, STEPS, seeds=(0, 1))
    assert other.mean() > 0.06, f"other noise: mean |fp32 - fp32| = {other.mean():.4f}"
    quant = json.loads((int8 / MANIFEST).read_text())["quantization"]
    assert quant["calibration"]["flow_noise_seed"] == 0
    # every unrolled Euler step's velocity layer stays fp32 (head_output_nodes)
    assert len(quant["graphs"]["chunk"]["fp32_nodes"]) >= FLOW["flow_steps"]


def test_the_sensitivity_search_weighs_each_linear_weight_once_over_the_unrolled_steps(flow_int8):
    """The exporter feeds Linear weights through a Transpose: grouped by the weight behind it, the
    flow head's layers are one candidate each, not one per unrolled step (the 5M flow head: 39 groups
    where per-node grouping gave 254 quantizations and did not finish)."""
    from minerva_models.onnx_quantize import _weight_groups, head_output_nodes

    _, fp32, _, _ = flow_int8
    model = onnx.load(str(fp32 / "chunk.onnx"))
    output = head_output_nodes(model)
    groups = _weight_groups(model, output)
    steps = FLOW["flow_steps"]
    assert len(output) == steps and any(len(g) == steps for g in groups)  # shared by all ten steps
    assert all(len(g) in (1, steps) for g in groups)
    products = [n for n in model.graph.node if n.op_type in ("MatMul", "Gemm") and n.name not in output]
    assert len(groups) < len(products) / 2  # far fewer quantizations than weighted products


def test_quantizing_without_demos_names_the_flag(int8_export, tmp_path):
    _, _, _, ckpt = int8_export
    from minerva_models import load_checkpoint

    policy, info = load_checkpoint(ckpt)
    bare = save_checkpoint(tmp_path / "bare", policy, task_map=info.task_map, extra={"tasks": TASKSET})
    with pytest.raises(CapfloorError) as err:
        export_onnx_int8(bare, tmp_path / "out")
    assert "--calib-demos" in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "out").exists()
    with pytest.raises(CapfloorError, match="--calib-demos"):
        export_onnx_int8(bare, tmp_path / "out", calib_demos=tmp_path / "no-such-demos")


def test_cli_export_int8_refuses_a_checkpoint_without_demos(int8_export, tmp_path):
    import subprocess
    import sys

    _, _, _, ckpt = int8_export
    from minerva_models import load_checkpoint

    policy, info = load_checkpoint(ckpt)
    bare = save_checkpoint(tmp_path / "bare", policy, task_map=info.task_map, extra={})
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            "from capfloor.cli import main; main()",
            "export",
            str(bare),
            "--quantize",
            "int8",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0, (done.stdout, done.stderr)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "--calib-demos DIR" in lines[0], done.stderr


def test_a_search_with_quantize_int8_reports_the_floors_int8_size_latency_and_success(
    flow_int8, tmp_path, monkeypatch
):
    """``capfloor search --quantize int8``: the floor's measurement quantizes its export on the study's
    own demos (``train.dataset``) and times it, and rolls the floor out as int8; the report gives its
    bytes beside the fp32 ones and its int8 closed-loop success beside the search's fp32 one. The
    setting is stored in the study: a resumed search without it keeps it, ``none`` turns it off."""
    import functools
    import shutil

    from test_export import _oracle_study

    from capfloor.search import entry, run_search
    from capfloor.search.report import report_run

    data, fp32, _, ckpt = flow_int8
    # the floor's timing at 2 steps and 16 calibration windows (the search's are 100 and 256)
    measure = functools.partial(entry.measure_floor_latency, steps=2, warmup=1, calib_frames=16)
    monkeypatch.setattr(entry, "measure_floor_latency", measure)
    # and its int8 closed loop on one init state of each task (the search's: every init it evaluated)
    monkeypatch.setattr(entry, "measure_floor_int8", functools.partial(entry.measure_floor_int8, max_inits=1))
    cfg = _oracle_study("int8", 0.95, seed=5, max_trainings=8)
    cfg.train["dataset"] = str(data.root)  # the study's demos: what the trial checkpoints trained on
    run, spec = tmp_path / "run", {"kind": "oracle", "oracle_seed": 5}
    state = run_search(cfg, run_dir=run, backend_spec=spec, progress=False, quantize="int8")
    first = min(state.floor.records, key=lambda r: r.seed)
    floor_ckpt = run / "trials" / first.key / "train" / "checkpoint"
    shutil.copytree(ckpt, floor_ckpt)  # the oracle trains none: the floor's seed-0 trial gets one
    shutil.copytree(fp32, run / "floor" / "onnx")  # its fp32 export (tens of seconds to redo)
    latency = run / "floor" / "latency.json"

    run_search(cfg, run_dir=run, backend_spec=spec, progress=False)  # resumed without the flag: kept
    measured = json.loads(latency.read_text())
    assert set(measured["ms_per_control_step"]) == {"torch", "onnx", "onnx-int8"}
    assert set(measured["ms_per_control_step"]["onnx-int8"]) == {"1", "2"}
    assert set(measured["int8_vs_fp32"]) == {"1", "2"}
    int8 = run / "floor" / "onnx-int8"
    assert measured["onnx_int8_export"] == str(int8)
    calib = json.loads((int8 / MANIFEST).read_text())["quantization"]["calibration"]
    assert (
        calib["source"] == str(data.root)
        and calib["windows"] == 16 == measured["int8_calibration"]["windows"]
    )

    rep = report_run(run)
    size = rep.size
    safetensors = (floor_ckpt / "model.safetensors").stat().st_size
    onnx_bytes = sum(p.stat().st_size for p in (run / "floor" / "onnx").rglob("*") if p.is_file())
    int8_bytes = sum(p.stat().st_size for p in int8.rglob("*") if p.is_file())
    assert (size["checkpoint_bytes"], size["onnx_bytes"], size["onnx_int8_bytes"]) == (
        safetensors,
        onnx_bytes,
        int8_bytes,
    )
    assert size["onnx_int8_bytes"] < size["onnx_bytes"], size  # int8 weights: a smaller export
    assert measured["bytes"] == {"checkpoint": safetensors, "onnx": onnx_bytes, "onnx-int8": int8_bytes}
    md = (run / "report" / "floor.md").read_text()
    assert f"fp32: model.safetensors {safetensors / 1e3:.2f} kB ({safetensors:,} bytes)" in md, md
    assert f"ONNX export {onnx_bytes / 1e6:.2f} MB ({onnx_bytes:,} bytes)" in md
    assert f"int8 ONNX export {int8_bytes / 1e6:.2f} MB ({int8_bytes:,} bytes)" in md
    assert f"({size['int8_vs_fp32_onnx']:.2f}x the fp32 export)" in md
    assert "latency per control step at 1/2 threads: onnx " in md and "onnx-int8 " in md
    assert f"the fp32 ONNX step; calibrated on 16 windows of {data.root}" in md
    assert json.loads((run / "report" / "floor.json").read_text())["size"] == size

    # the int8 closed loop: the floor's checkpoint rolled out by ONNX Runtime int8, beside the search's
    # own evaluation of it (the oracle's counts in trials/KEY/eval.jsonl)
    rows = [json.loads(line) for line in (floor_ckpt.parent.parent / "eval.jsonl").read_text().splitlines()]
    k = sum(c[0] for row in rows for c in row["per_suite"].values())
    n = sum(c[1] for row in rows for c in row["per_suite"].values())
    closed = json.loads((run / "floor" / "int8_eval.json").read_text())
    assert closed["int8"]["runtime"] == "onnx-int8" and closed["int8"]["inits"] == 1
    assert closed["int8"]["rollouts"] == 2 and 0 <= closed["int8"]["successes"] <= 2  # two tasks, one init
    assert (closed["fp32"]["successes"], closed["fp32"]["rollouts"]) == (k, n) and n > 2
    assert closed["fp32"]["inits"] == max(row["inits"][1] for row in rows) and not closed["same_inits"]
    assert rep.int8 == closed == json.loads((run / "report" / "floor.json").read_text())["int8"]
    lo, hi = closed["int8"]["ci95"]
    assert (
        f"int8 closed loop (ONNX Runtime int8): {100 * closed['int8']['success']:.1f}% "
        f"[{100 * lo:.1f}-{100 * hi:.1f}] over 2 rollouts (init states 0-0); fp32 (torch, the search's "
        f"evaluation): {100 * k / n:.1f}%"
    ) in md, md

    # measured again after the file is gone: the stored setting still asks for int8, whose export
    # of the same weights and demos is reused
    stamp = (int8 / MANIFEST).stat().st_mtime_ns
    closed_stamp = (run / "floor" / "int8_eval.json").stat().st_mtime_ns
    latency.unlink()
    run_search(cfg, run_dir=run, backend_spec=spec, progress=False)
    assert "onnx-int8" in json.loads(latency.read_text())["ms_per_control_step"]
    assert (int8 / MANIFEST).stat().st_mtime_ns == stamp
    assert (run / "floor" / "int8_eval.json").stat().st_mtime_ns == closed_stamp  # the same floor's
    latency.unlink()
    run_search(cfg, run_dir=run, backend_spec=spec, progress=False, quantize="none")
    assert set(json.loads(latency.read_text())["ms_per_control_step"]) == {"torch", "onnx"}
    again = report_run(run)
    assert again.size["onnx_int8_bytes"] is None and again.int8 is None
    assert "int8 closed loop" not in (run / "report" / "floor.md").read_text()


def test_a_search_evaluates_its_trials_with_the_runtime_eval_runtime_names(flow_int8, tmp_path, monkeypatch):
    """``--set eval.runtime=onnx-int8``: validated with the study, and each trial's rollouts run the
    int8 export (here the module's, in place of the export the evaluator would make of the trial)."""
    from capfloor.configs.study import apply_overrides, resolve_study
    from capfloor.search.train_eval import TrainEvalBackend

    _, _, int8, ckpt = flow_int8
    cfg = apply_overrides(resolve_study(None, TASKSET), ["eval.runtime=onnx-int8", "eval.max_inits=1"])
    assert cfg.eval.runtime == "onnx-int8"
    with pytest.raises(CapfloorError, match="eval.runtime='tflite'") as err:
        apply_overrides(cfg, ["eval.runtime=tflite"])
    assert "onnx-int8" in str(err.value) and "\n" not in str(err.value)
    asked = []

    def int8_export(checkpoint, out, *args, **kwargs):
        asked.append(checkpoint)
        return int8

    monkeypatch.setattr("capfloor.deploy.quantize.export_onnx_int8", int8_export)
    backend = TrainEvalBackend(cfg)
    with backend.evaluator(ckpt) as run:
        counts = run(range(1))
    assert asked == [ckpt]
    assert sum(n for _, n in counts.per_suite.values()) == 2  # one rollout of each task, by ONNX Runtime int8


def test_cli_search_refuses_a_bad_quantize_on_one_line(tmp_path):
    import subprocess
    import sys

    for args, says in (
        (["--quantize", "int4"], "--quantize int4 (choose one of int8, none)"),
        (["--quantize", "int8", "--no-bench"], "drop --no-bench"),
    ):
        done = subprocess.run(
            [sys.executable, "-c", "from capfloor.cli import main; main()", "search", *args],
            capture_output=True,
            text=True,
            cwd=tmp_path,
        )
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        assert done.returncode != 0 and len(lines) == 1 and says in lines[0], done.stderr
        assert not (tmp_path / "runs").exists()  # refused before anything is written
