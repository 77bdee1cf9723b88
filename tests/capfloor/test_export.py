"""capfloor.deploy.onnx and minerva_models.onnx_policy: ONNX graphs that act as the PyTorch policy does.

Each head is exported once per module (torch's dynamo exporter takes tens of seconds on 2 shared
cores); the zero-initialised output layers get random weights first, so that the actions depend on
the images, the state and the noise and a broken graph cannot pass by predicting a constant. The l1
policy is shaped for the tabletop task set and is also rolled out in its simulator under both
runtimes; ``benchmarks/onnx_rollouts.py`` does that for a trained checkpoint on all 50 init states of
every task.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from _minerva_tiny import STATS, TINY, tiny_config

from capfloor.common.errors import CapfloorError
from capfloor.deploy.onnx import EXPORT_FORMATS, ONNX_OPSET, export
from minerva_models import MinervaConfig, MinervaError, MinervaPolicy, make_executor, save_checkpoint
from minerva_models.onnx_policy import MANIFEST, OnnxPolicy

TABLETOP = "tabletop_spatial"
TASKS = {0: "pick up the red block", 1: "open the drawer", 2: "push the button"}


def _config(head: str, **overrides) -> MinervaConfig:
    """The shared tiny config with two head blocks, not four: the exporter's time grows with the
    graph, and its 3 flow steps are unrolled like the deployed 10."""
    return tiny_config(head=head, head_depth=2, **overrides)


def _policy(head: str, **overrides) -> MinervaPolicy:
    policy = MinervaPolicy(_config(head, **overrides), seed=0)
    policy.set_normalization(STATS)
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in policy.parameters():
            if not p.any():  # AdaLN-Zero, FiLM and the output layer start at zero
                p.copy_(torch.randn(p.shape, generator=g) * 0.3)
        for m in policy.modules():  # eval-mode BatchNorm statistics that are not the identity
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.running_mean.shape, generator=g) * 0.1)
                m.running_var.copy_(torch.rand(m.running_var.shape, generator=g) + 0.5)
    return policy.eval()


_EXPORTS: dict[str, tuple] = {}


def _exported(head: str, tmp_path_factory) -> tuple:
    """(torch policy, checkpoint dir, ONNX export dir), exported once per head for the module."""
    if head not in _EXPORTS:
        root = tmp_path_factory.mktemp(f"export_{head}")
        if head == "l1":  # shaped for the tabletop task set: a 64 px camera, resized to 72 in the graph
            from capfloor.tasksets import get_taskset
            from capfloor.train import default_image_sizes

            ts = get_taskset(TABLETOP)
            image_size, crop_size = default_image_sizes(ts.resolution)
            policy = _policy(head, n_tasks=len(ts.tasks), image_size=image_size, crop_size=crop_size)
            task_map, extra = {t.task_id: t.instruction for t in ts.tasks}, {"data_resolution": ts.resolution}
        else:
            policy, task_map, extra = _policy(head), TASKS, {"data_resolution": TINY["image_size"]}
        ckpt = save_checkpoint(root / "ck", policy, task_map=task_map, extra=extra)
        _EXPORTS[head] = (policy, ckpt, export(ckpt, "onnx", root / "onnx"))
    return _EXPORTS[head]


@pytest.fixture(scope="module", params=["l1", "flow"])
def exported(request, tmp_path_factory):
    return _exported(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def exported_l1(tmp_path_factory):
    return _exported("l1", tmp_path_factory)


def _observations(cfg, size: int, n: int, seed: int = 0, batch: int | None = None):
    """Random frames whose content drifts step to step (and a drifting state), as a camera's would."""
    rng = np.random.default_rng(seed)
    lead = () if batch is None else (batch,)
    base = {v: rng.integers(0, 256, (*lead, size, size, 3)) for v in cfg.views}
    for t in range(n):
        obs = {
            f"observation.images.{v}": np.clip(
                base[v] + rng.integers(-40, 41, base[v].shape) + 3 * t, 0, 255
            ).astype(np.uint8)
            for v in cfg.views
        }
        obs["observation.state"] = (rng.normal(size=(*lead, cfg.state_dim)) + 0.05 * t).astype(np.float32)
        yield obs


def _rollout_pair(policy, onnx_policy, strategy: str, steps: int, task, batch=None, **kwargs):
    """Actions (steps, ..., A) of the same executor driving each runtime on the same observations."""
    torch_ex = make_executor(strategy, policy, seed=7, **kwargs)
    onnx_ex = make_executor(strategy, onnx_policy, seed=7, **kwargs)
    torch_ex.reset(task)
    onnx_ex.reset(task)
    a, b = [], []
    for obs in _observations(policy.config, onnx_policy.input_size, steps, batch=batch):
        a.append(torch_ex.act(obs))
        b.append(onnx_ex.act(obs))
    return np.stack(a), np.stack(b)


def test_onnx_actions_match_pytorch_over_200_control_steps(exported):
    policy, _, out = exported
    onnx_policy = OnnxPolicy(out, threads=1)
    torch_actions, onnx_actions = _rollout_pair(policy, onnx_policy, "temporal_ensembling", 200, task=1)
    assert torch_actions.shape == (200, 7)
    assert np.abs(torch_actions - onnx_actions).max() <= 1e-4
    assert torch_actions.std(axis=0).min() > 1e-3  # the actions follow the observations


def test_the_task_graph_encodes_every_task_as_the_generic_graph_does(exported):
    """encode_task.onnx (FiLM folded per task and view) against encode.onnx (FiLM in the graph)."""
    policy, _, out = exported
    fast, generic = OnnxPolicy(out, threads=1), OnnxPolicy(out, threads=1, use_task_graph=False)
    cfg, n = policy.config, policy.config.n_tasks
    rng = np.random.default_rng(3)
    frame = rng.integers(0, 256, (1, 1, cfg.n_views, 3, fast.input_size, fast.input_size), dtype=np.uint8)
    images = torch.from_numpy(np.repeat(frame, n, axis=0))  # the same frame under every task
    task = torch.arange(n)
    a, b = fast.encode_frames(images, task), generic.encode_frames(images, task)
    assert a.shape == (n, 1, cfg.n_views, cfg.view_feature_dim)
    assert (a - b).abs().max() <= 1e-5
    assert sorted(fast._task_sessions) == list(range(n)) and not generic._task_sessions
    assert (a[0] - a[1]).abs().max() > 1e-3  # each task's folded weights differ
    with torch.inference_mode():
        ref = policy.encode_frames(images, task)
    assert (a - ref).abs().max() <= 1e-5


def test_every_strategy_and_a_batch_of_envs_match_pytorch(exported):
    policy, _, out = exported
    onnx_policy = OnnxPolicy(out, threads=1)
    strategies = [("chunking", {"horizon": 4})]
    if policy.config.head == "flow":
        strategies += [("bid", {"horizon": 4, "n_candidates": 3}), ("rtc", {"horizon": 4})]
    for strategy, kwargs in strategies:
        a, b = _rollout_pair(policy, onnx_policy, strategy, 24, task=np.array([0, 2]), batch=2, **kwargs)
        assert a.shape == (24, 2, 7)
        assert np.abs(a - b).max() <= 1e-4, strategy
    # non-incremental encoding (the whole history every step) goes through the same graph
    a, b = _rollout_pair(policy, onnx_policy, "temporal_ensembling", 10, task=0, incremental=False)
    assert np.abs(a - b).max() <= 1e-4


def test_manifest_describes_the_graphs_and_the_normalisation(exported):
    policy, ckpt, out = exported
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["opset"] == ONNX_OPSET and manifest["manifest_version"] == 1
    assert MinervaConfig.from_dict(manifest["config"]) == policy.config
    assert manifest["views"] == list(policy.config.views)
    assert manifest["normalization"] == policy.get_normalization()
    assert manifest["state_names"] == [f"state_{i}" for i in range(8)]  # no dataset to name them
    assert len(manifest["action_names"]) == 7
    assert manifest["tasks"] == json.loads((ckpt / "tasks.json").read_text())
    size = 64 if policy.config.head == "l1" else 36
    assert manifest["checkpoint_extra"] == {"data_resolution": size} and manifest["input_size"] == size
    inputs = manifest["graphs"]["chunk"]["inputs"]
    expected = ["features", "state", "task_index"]
    if policy.config.head == "flow":
        expected += ["noise", "inpaint_target", "inpaint_weight"]
    assert inputs == expected
    for graph in manifest["graphs"].values():
        assert (out / graph["file"]).is_file()
    # the graphs alone (raw state in, raw actions out) reproduce predict_chunk: normalisation is inside
    import onnxruntime as ort

    cfg = policy.config
    g = torch.Generator().manual_seed(3)
    images = torch.randint(0, 256, (2, cfg.n_obs_steps, 2, 3, size, size), generator=g, dtype=torch.uint8)
    state = torch.randn(2, cfg.n_obs_steps, 8, generator=g) * 3 + 1
    task = torch.tensor([2, 0])
    encode = ort.InferenceSession(str(out / "encode.onnx"))
    chunk = ort.InferenceSession(str(out / "chunk.onnx"))
    (feats,) = encode.run(
        None, {"images": images.flatten(0, 1).numpy(), "task_index": task.repeat_interleave(2).numpy()}
    )
    feeds = {
        "features": feats.reshape(2, cfg.n_obs_steps, 2, -1),
        "state": state.numpy(),
        "task_index": task.numpy(),
    }
    if cfg.head == "flow":
        shape = (2, cfg.chunk_size, 7)
        feeds["noise"] = np.zeros(shape, np.float32)
        feeds["inpaint_target"] = feeds["inpaint_weight"] = np.zeros(shape, np.float32)
    raw, _ = chunk.run(None, feeds)
    with torch.inference_mode():
        expected_chunk = policy.predict_chunk(images, state, task, temperature=0.0)
    assert np.abs(raw - expected_chunk.numpy()).max() <= 1e-4


def test_an_export_prints_none_of_the_exporters_custom_op_warnings(tmp_path):
    # With torchvision imported (lerobot imports it in a search), torch's exporter logged 4 warning
    # lines per graph for roi_align and roi_pool's unannotated parameters: 12 in make demo's report.
    # A process of its own: torch's log handler writes to the stderr it found at import.
    ckpt = save_checkpoint(
        tmp_path / "ck", _policy("l1"), task_map=TASKS, extra={"data_resolution": TINY["image_size"]}
    )
    code = (
        "import sys, logging, torchvision\n"
        "from capfloor.deploy.onnx import export\n"
        "level = logging.getLogger('torch.onnx').level\n"
        "export(sys.argv[1], 'onnx', sys.argv[2])\n"
        "assert logging.getLogger('torch.onnx').level == level, 'the logger was not put back'\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", code, str(ckpt), str(tmp_path / "onnx")], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert "Missing annotation" not in run.stderr and (tmp_path / "onnx" / "manifest.json").is_file()


def test_bad_exports_and_bad_export_dirs_give_one_line_errors(exported, tmp_path):
    _, ckpt, out = exported
    bad = tmp_path / "old"
    bad.mkdir()
    for name in ("model.safetensors", "stats.json", "tasks.json"):
        (bad / name).write_bytes((ckpt / name).read_bytes())
    meta = json.loads((ckpt / "config.json").read_text())
    (bad / "config.json").write_text(json.dumps({**meta, "format_version": 99}))
    manifest = json.loads((out / MANIFEST).read_text())
    stale = tmp_path / "stale"
    stale.mkdir()
    (stale / MANIFEST).write_text(json.dumps({**manifest, "manifest_version": 0}))
    cases = [
        (lambda: export(tmp_path / "missing", "onnx", tmp_path / "o"), CapfloorError, "is not a directory"),
        (lambda: export(bad, "onnx", tmp_path / "o"), MinervaError, "format_version=99"),
        (lambda: export(ckpt, "tflite", tmp_path / "o"), CapfloorError, "unknown export format 'tflite'"),
        (lambda: OnnxPolicy(tmp_path), MinervaError, "has no manifest.json"),
        (lambda: OnnxPolicy(stale), MinervaError, "manifest_version=0"),
        (lambda: OnnxPolicy(out, threads=0), MinervaError, "threads=0"),
    ]
    for call, kind, match in cases:
        with pytest.raises(kind, match=match) as err:
            call()
        assert "\n" not in str(err.value)
    assert not (tmp_path / "o").exists()
    assert "onnx" in EXPORT_FORMATS
    onnx_policy = OnnxPolicy(out)
    with pytest.raises(MinervaError, match="ONNX encoder takes"):
        onnx_policy.encode_frames(torch.zeros(1, 1, 2, 3, 40, 40, dtype=torch.uint8), torch.tensor([0]))
    s = onnx_policy.input_size
    with pytest.raises(MinervaError, match="task index"):
        onnx_policy.encode_frames(torch.zeros(1, 1, 2, 3, s, s, dtype=torch.uint8), torch.tensor([99]))


def test_cli_export_reports_a_missing_checkpoint_on_one_line(tmp_path, capsys, monkeypatch):
    from capfloor import cli

    monkeypatch.setattr(
        "sys.argv", ["capfloor", "export", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]
    )
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: checkpoint") and "is not a directory" in err and "\n" not in err


def test_bench_times_the_onnx_runtime_under_the_same_keys(exported):
    from capfloor.deploy.bench import bench_policy

    policy, _, out = exported
    torch_result = bench_policy(policy, threads=1, steps=3, warmup=1)
    onnx_result = bench_policy(policy, threads=1, steps=3, warmup=1, runtime="onnx", onnx_dir=out)
    assert set(onnx_result) == set(torch_result)
    assert (onnx_result["runtime"], torch_result["runtime"]) == ("onnx", "torch")
    assert onnx_result["params_total"] == torch_result["params_total"]
    assert onnx_result["ms_per_control_step"] > 0 and onnx_result["ms_head"] > 0
    with pytest.raises(CapfloorError, match="unknown runtime"):
        bench_policy(policy, threads=1, steps=1, runtime="tensorrt")


def test_an_onnx_runtime_without_a_directory_removes_its_export_with_the_runner(exported_l1):
    """``capfloor bench --runtime onnx`` exports into a temporary directory: it lives as long as the
    runner (which opens per-task graphs lazily) and is gone after it, not left in /tmp per call."""
    import gc

    from capfloor.deploy.bench import make_runtime

    policy, _, _ = exported_l1
    runner = make_runtime("onnx", policy, threads=1)
    export_dir = runner.path
    assert (export_dir / "manifest.json").is_file()
    images = torch.zeros((1, 1, 2, 3, runner.input_size, runner.input_size), dtype=torch.uint8)
    runner.encode_frames(images, torch.tensor([1]))  # opens a task graph from the directory
    del runner
    gc.collect()
    assert not export_dir.parent.exists()


def test_floor_latency_exports_and_times_both_runtimes(exported_l1, tmp_path):
    import shutil

    from capfloor.deploy.bench import floor_latency
    from capfloor.deploy.onnx import onnx_export_is_current

    _, ckpt, out = exported_l1
    assert onnx_export_is_current(ckpt, out) and not onnx_export_is_current(ckpt, tmp_path)
    # the module's export of these weights stands in for the one floor_latency would write (tens of
    # seconds of tracing), and is kept as it is
    shutil.copytree(out, tmp_path / "report" / "onnx")
    result = floor_latency(ckpt, tmp_path / "report", threads=(1, 2), steps=2, warmup=1)
    assert result["onnx_export"] == str(tmp_path / "report" / "onnx")
    assert (tmp_path / "report" / "onnx" / MANIFEST).read_text() == (out / MANIFEST).read_text()
    for runtime in ("torch", "onnx"):
        assert set(result["ms_per_control_step"][runtime]) == {"1", "2"}
        assert all(v > 0 for v in result["ms_per_control_step"][runtime].values())
    assert set(result["onnx_speedup"]) == {"1", "2"} and result["head"] == "l1"
    assert json.loads(json.dumps(result)) == result


def test_onnx_actions_on_rendered_tabletop_frames_match_pytorch(exported_l1):
    from capfloor.tasksets import get_taskset
    from minerva_models import load_checkpoint

    _, ckpt, out = exported_l1
    ts = get_taskset(TABLETOP)
    policy, _ = load_checkpoint(ckpt)
    onnx_policy = OnnxPolicy(out, threads=1)
    for task_id, init in ((0, 0), (3, 7)):
        task = ts.tasks[task_id]
        env = ts.make_env(task)
        try:
            obs = env.reset(init)
            torch_ex = make_executor("temporal_ensembling", policy, seed=11)
            onnx_ex = make_executor("temporal_ensembling", onnx_policy, seed=11)
            torch_ex.reset(task_id)
            onnx_ex.reset(task_id)
            worst, actions = 0.0, []
            for _ in range(task.max_steps):
                a, b = torch_ex.act(obs), onnx_ex.act(obs)
                worst = max(worst, float(np.abs(a - b).max()))
                actions.append(a)
                obs, success, done = env.step(np.asarray(a, dtype=np.float32))
                if success or done:
                    break
        finally:
            env.close()
        assert worst <= 1e-4, (task_id, init, worst)
        assert np.std(actions, axis=0).max() > 1e-3  # the policy reacts to what it sees


def test_evaluation_workers_give_the_same_episodes_under_both_runtimes(exported_l1):
    from capfloor.evaluate import worker as ev

    _, ckpt, out = exported_l1
    episodes = {}
    for runtime, onnx_dir in (("torch", None), ("onnx", str(out))):
        ev.worker_init(str(ckpt), TABLETOP, "temporal_ensembling", None, onnx_dir=onnx_dir)
        try:
            assert isinstance(ev.WORKER["policy"], OnnxPolicy) == (runtime == "onnx")
            episodes[runtime] = [ev.run_episode(job) for job in ((1, 0), (2, 5))]
        finally:
            for env in ev.WORKER["envs"].values():
                env.close()
            ev.WORKER.clear()
    assert episodes["onnx"] == episodes["torch"]


def _oracle_study(name: str, target: float, seed: int = 0, **decision):
    """A search of the paper curve's simulated oracle over the curve's span of sizes."""
    import math

    from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
    from capfloor.search import PAPER_CURVE, OracleBackend

    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    return StudyConfig(
        name=name,
        tasks="oracle",
        target=target,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=DecisionConfig(**decision),
        seed=seed,
    )


def test_a_finished_search_reports_its_floors_latency_and_export(exported_l1, tmp_path):
    import shutil

    from capfloor.search import run_search
    from capfloor.search.entry import floor_checkpoint, measure_floor_latency
    from capfloor.search.report import report_run

    _, ckpt, out = exported_l1
    cfg = _oracle_study("latency", 0.9)
    run = tmp_path / "run"
    state = run_search(cfg, run_dir=run, backend_spec={"kind": "oracle"}, progress=False)
    assert state.done and state.floor is not None
    from capfloor.search.report import load_run

    _, records = load_run(run)
    assert floor_checkpoint(records, cfg, run) is None  # the oracle trains no checkpoint
    # the floor's seed-0 trial gets a real checkpoint (and its export, which would take tens of seconds)
    first = min(state.floor.records, key=lambda r: r.seed)
    shutil.copytree(ckpt, run / "trials" / first.key / "train" / "checkpoint")
    shutil.copytree(out, run / "floor" / "onnx")
    assert floor_checkpoint(records, cfg, run) == run / "trials" / first.key / "train" / "checkpoint"
    path = measure_floor_latency(records, cfg, run, steps=2, warmup=1)
    assert path == run / "floor" / "latency.json"
    rep = report_run(run)
    assert set(rep.latency["ms_per_control_step"]) == {"torch", "onnx"}
    md = (run / "report" / "floor.md").read_text()
    assert "latency per control step at 1/2 threads: onnx" in md and str(run / "floor" / "onnx") in md
    assert json.loads((run / "report" / "floor.json").read_text())["latency"]["onnx_export"] == str(
        run / "floor" / "onnx"
    )


def test_a_finished_search_exports_its_floor_as_a_lerobot_pretrained_model_once(exported_l1, tmp_path):
    import shutil
    from pathlib import Path

    from capfloor.deploy.lerobot import import_lerobot, is_lerobot_pretrained
    from capfloor.search import run_search
    from capfloor.search.floor_lerobot import export_floor_lerobot, floor_lerobot_of
    from capfloor.search.report import load_run, report_run
    from minerva_models import load_checkpoint

    _, ckpt, _ = exported_l1
    cfg = _oracle_study("lerobot", 0.9)
    run = tmp_path / "run"
    state = run_search(cfg, run_dir=run, backend_spec={"kind": "oracle"}, progress=False)
    assert not (run / "floor" / "pretrained_model").exists()  # the oracle trains no checkpoint
    _, records = load_run(run)
    first = min(state.floor.records, key=lambda r: r.seed)
    floor = run / "trials" / first.key / "train" / "checkpoint"
    shutil.copytree(ckpt, floor)
    out = export_floor_lerobot(floor, run)
    assert out == str(run / "floor" / "pretrained_model") and is_lerobot_pretrained(out)
    # lerobot's format holds the floor's weights: imported back, they are the checkpoint's
    back, _ = load_checkpoint(import_lerobot(out, tmp_path / "back"))
    want, _ = load_checkpoint(floor)
    got, ref = back.state_dict(), want.state_dict()
    assert got.keys() == ref.keys() and all(got[k].equal(ref[k]) for k in ref)
    stamp = (Path(out) / "model.safetensors").stat().st_mtime_ns
    assert export_floor_lerobot(floor, run) == out  # the same floor: not written again
    assert (Path(out) / "model.safetensors").stat().st_mtime_ns == stamp
    assert floor_lerobot_of(run, run / "trials" / "9999" / "train" / "checkpoint") is None  # another floor
    rep = report_run(run)
    assert rep.lerobot_export == out
    assert f"lerobot pretrained_model: {out}" in (run / "report" / "floor.md").read_text()


def test_a_search_stopped_by_its_trial_budget_measures_its_best_floor_so_far(exported_l1, tmp_path):
    """A search that ends with its trial budget spent still hands back a checkpoint: run_search
    measures it (once), and the report shows a measurement only for the floor it names now."""
    import os
    import shutil

    from capfloor.search import run_search
    from capfloor.search.report import report_run

    _, ckpt, out = exported_l1
    cfg = _oracle_study("spent", 0.95, seed=5, max_trainings=8)
    run, spec = tmp_path / "run", {"kind": "oracle", "oracle_seed": 5}
    state = run_search(cfg, run_dir=run, backend_spec=spec, progress=False)
    assert not state.done and state.reason == "trial budget spent" and state.floor is not None
    latency = run / "floor" / "latency.json"
    assert not latency.exists()  # the oracle trains no checkpoint
    first = min(state.floor.records, key=lambda r: r.seed)
    floor_ckpt = run / "trials" / first.key / "train" / "checkpoint"
    shutil.copytree(ckpt, floor_ckpt)
    shutil.copytree(out, run / "floor" / "onnx")  # the export of these weights (tens of seconds to redo)

    again = run_search(cfg, run_dir=run, backend_spec=spec, progress=False)  # nothing left to train
    assert again.reason == "trial budget spent" and again.floor.params == state.floor.params
    measured = json.loads(latency.read_text())
    assert measured["checkpoint"] == str(floor_ckpt)
    assert set(measured["ms_per_control_step"]) == {"torch", "onnx"}
    rep = report_run(run)
    assert rep.status.startswith("stopped: trial budget spent") and rep.latency == measured
    md = (run / "report" / "floor.md").read_text()
    assert "latency per control step at 1/2 threads" in md
    # the floor in bytes, fp32 only (the search ran without --quantize): read from the files
    safetensors = (floor_ckpt / "model.safetensors").stat().st_size
    onnx_bytes = sum(p.stat().st_size for p in (run / "floor" / "onnx").rglob("*") if p.is_file())
    assert rep.size["params"] == rep.floor["params"] == state.floor.params
    assert (rep.size["checkpoint_bytes"], rep.size["onnx_bytes"]) == (safetensors, onnx_bytes)
    assert measured["bytes"] == {"checkpoint": safetensors, "onnx": onnx_bytes}
    assert rep.size["onnx_int8_bytes"] is None and "onnx-int8" not in measured["ms_per_control_step"]
    assert f"model.safetensors {safetensors / 1e3:.2f} kB ({safetensors:,} bytes)" in md
    assert f"ONNX export {onnx_bytes / 1e3:.2f} kB ({onnx_bytes:,} bytes)" in md and "int8" not in md
    assert json.loads((run / "report" / "floor.json").read_text())["size"] == rep.size

    stamp = os.stat(latency).st_mtime_ns
    run_search(cfg, run_dir=run, backend_spec=spec, progress=False)
    assert os.stat(latency).st_mtime_ns == stamp  # the same floor is not measured twice

    # a measurement of another floor (before a resumed search moved it) is not shown as this one's
    other = run / "trials" / "9999" / "train" / "checkpoint"
    latency.write_text(json.dumps({**measured, "checkpoint": str(other)}))
    rep = report_run(run)
    assert rep.latency is None and "latency per control step" not in (run / "report" / "floor.md").read_text()
    assert rep.size["checkpoint_bytes"] == safetensors and rep.size["onnx_bytes"] is None  # not its export


def test_an_untrained_policy_exports_its_task_graph(tmp_path):
    """Zero-initialised FiLM makes many folded biases equal: no exporter pass may merge them away
    (``capfloor bench PRESET --runtime onnx`` exports an untrained preset)."""
    policy = MinervaPolicy(_config("l1"), seed=0).eval()
    out = export(save_checkpoint(tmp_path / "ck", policy, task_map=TASKS), "onnx", tmp_path / "onnx")
    fast, generic = OnnxPolicy(out), OnnxPolicy(out, use_task_graph=False)
    images = torch.randint(0, 256, (3, 1, 2, 3, fast.input_size, fast.input_size), dtype=torch.uint8)
    task = torch.tensor([0, 2, 1])
    assert (fast.encode_frames(images, task) - generic.encode_frames(images, task)).abs().max() <= 1e-5
    assert sorted(fast._task_sessions) == [0, 1, 2]


_POOL_PROBE = """
import json, os, sys
import numpy as np
from minerva_models.onnx_policy import OnnxPolicy

def threads():
    return len(os.listdir("/proc/self/task"))

before = threads()
policy = OnnxPolicy(sys.argv[1], threads=int(sys.argv[2]), spinning=True)
built = threads()
s, cfg = policy.input_size, policy.config
frames = np.zeros((1, 1, cfg.n_views, 3, s, s), np.uint8)
features = [policy.encode_frames(frames, [task]).flatten()[:4].tolist() for task in range(3)]
print(json.dumps({"built": built - before, "per_task": threads() - built, "features": features}))
"""


def test_only_the_encoders_sessions_get_pool_threads(exported_l1):
    """At 2 threads the encoder's sessions (one per task) each start a pool worker and the chunk graph
    runs on the calling thread: a pool of its own spun against the encoder's on the same two cores
    (2 threads were slower than 1). Threads are counted per process, so each count runs in its own."""
    import subprocess
    import sys

    _, _, out = exported_l1
    runs = {}
    for n in (1, 2):
        done = subprocess.run(
            [sys.executable, "-c", _POOL_PROBE, str(out), str(n)], capture_output=True, text=True, check=True
        )
        runs[n] = json.loads(done.stdout.strip().splitlines()[-1])
    assert runs[2]["built"] == runs[1]["built"]  # the chunk session (and no unused generic encoder)
    assert runs[1]["per_task"] == 0 and runs[2]["per_task"] == 3  # one worker per task session
    assert runs[2]["features"] == runs[1]["features"]
