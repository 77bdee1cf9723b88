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
def int8_export(tmp_path_factory):
    """(demo data, fp32 export dir, int8 export dir, checkpoint dir) of a tiny L1 policy."""
    from capfloor.data import load_demos
    from capfloor.demos import record_demos
    from capfloor.tasksets import get_taskset
    from capfloor.train import default_image_sizes

    root = tmp_path_factory.mktemp("quantize")
    ts = get_taskset(TASKSET)
    record_demos(ts, root / "demos", episodes_per_task=2, progress=False)
    data = load_demos(root / "demos", ts, ts.resolution, progress=False)
    image_size, crop_size = default_image_sizes(ts.resolution)
    policy = _policy("l1", n_tasks=len(ts.tasks), image_size=image_size, crop_size=crop_size)
    policy.set_normalization(data.stats)
    extra = {"tasks": TASKSET, "dataset": str(root / "demos"), "data_resolution": ts.resolution}
    task_map = {t.task_id: t.instruction for t in ts.tasks}
    ckpt = save_checkpoint(root / "ck", policy, task_map=task_map, extra=extra)
    fp32 = export(ckpt, "onnx", root / "fp32")
    int8 = export_onnx_int8(ckpt, root / "int8", calib_frames=CALIB_WINDOWS)
    return data, fp32, int8, ckpt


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
    assert measured["error_kept"] < measured["error_int8"]
    chunk = onnx.load(str(int8 / "chunk.onnx"))
    kept = [n for n in chunk.graph.node if n.name in chunk_fp32]
    assert len(kept) == len(chunk_fp32) and all(n.op_type in ("MatMul", "Gemm") for n in kept)
    for graph in ("encode.onnx", "encode_task.onnx", "chunk.onnx"):  # really quantized
        ops = {n.op_type for n in onnx.load(str(int8 / graph)).graph.node}
        assert {"QuantizeLinear", "DequantizeLinear"} <= ops, graph
    tables = np.load(int8 / "encode_task.npz")
    assert any(tables[n].dtype == np.int8 for n in tables.files)  # the per-task int8 depthwise weights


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
