"""``capfloor export --quantize int8``: an int8 ONNX export calibrated on the checkpoint's own demos.

    export_onnx_int8("runs/t0/checkpoint", "deploy/int8")                       # demos from training
    export_onnx_int8(ckpt, out, calib_demos="data/tabletop", calib_frames=512)  # another dataset

The calibration windows are drawn from the LeRobot dataset the checkpoint was trained on (its
``extra["dataset"]``; ``calib_demos`` overrides it), at the camera's resolution (the frames the ONNX
encoder takes), ``n_obs_steps`` frames each with the history clamped at the episode's start as an
executor's is, spread evenly over the tasks. :func:`minerva_models.onnx_quantize.quantize_export` does
the quantization and says what stays fp32 and why.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from capfloor.common.errors import CapfloorError

__all__ = [
    "DEFAULT_CALIB_FRAMES",
    "calibration_from_demos",
    "export_onnx_int8",
    "synthetic_calibration",
]

DEFAULT_CALIB_FRAMES = 256  # windows; MinMax ranges settle well before (the parity test uses 64)


def _windows(data, rows: np.ndarray, n_obs: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames (N, T, V, 3, S, S) and states (N, T, sd) ending at ``rows``, oldest first."""
    offsets = np.arange(n_obs - 1, -1, -1)  # (T,)
    history = np.maximum(rows[:, None] - offsets[None], data.episode_start[rows][:, None])  # (N, T)
    return np.asarray(data.frames[history.reshape(-1)]).reshape(
        *history.shape, *data.frames.shape[1:]
    ), data.state[history]


def calibration_from_demos(checkpoint: str | Path, calib_demos: str | Path | None = None, windows: int = 256):
    """A :class:`CalibrationSet` of ``windows`` observation windows from the checkpoint's demos.

    Raises:
        CapfloorError: no demos to calibrate on (a one-line error naming ``--calib-demos``).
    """
    from capfloor.data import load_demos
    from capfloor.tasksets import get_taskset
    from minerva_models import load_checkpoint
    from minerva_models.onnx_quantize import CalibrationSet

    if isinstance(windows, bool) or not isinstance(windows, int) or windows < 1:
        raise CapfloorError(f"--calib-frames must be an integer >= 1, got {windows!r}")
    policy, info = load_checkpoint(checkpoint)
    cfg, extra = policy.config, info.extra
    dataset = calib_demos or extra.get("dataset")
    if not dataset or not Path(dataset).is_dir():
        what = f"{str(dataset)!r} is not a directory" if dataset else "it records no training dataset"
        raise CapfloorError(
            f"no demos to calibrate int8 on for {str(checkpoint)!r}: {what} "
            "(pass --calib-demos DIR, a LeRobot dataset of the checkpoint's task set)"
        )
    if not extra.get("tasks"):
        raise CapfloorError(
            f"checkpoint {str(checkpoint)!r} names no task set to match its demos to its task ids "
            "(export a checkpoint written by `capfloor train`)"
        )
    taskset = get_taskset(extra["tasks"])
    resolution = int(extra.get("data_resolution") or cfg.image_size)
    view_map = {key: view for view, key in (extra.get("view_keys") or {}).items()} or None
    data = load_demos(dataset, taskset, resolution, view_map=view_map, progress=False)
    # the checkpoint's embedding row of each task-set task, by instruction (as evaluation maps them)
    row_of = {str(text): int(i) for i, text in info.task_map.items()}
    policy_id = np.array([row_of.get(t.instruction, -1) for t in taskset.tasks], dtype=np.int64)
    task_of_row = policy_id[data.task_id]
    usable = np.flatnonzero(task_of_row >= 0)
    if usable.size == 0:
        raise CapfloorError(
            f"no demo in {str(dataset)!r} is of a task the checkpoint knows "
            "(pass --calib-demos DIR with demos of its task set)"
        )
    rng = np.random.default_rng(0)
    per_task = [usable[task_of_row[usable] == u] for u in np.unique(task_of_row[usable])]
    take = max(1, -(-windows // len(per_task)))  # ceil: every task gets its share
    rows = np.concatenate([rng.choice(r, min(take, r.size), replace=False) for r in per_task])
    rows = np.sort(rng.choice(rows, min(windows, rows.size), replace=False))
    images, state = _windows(data, rows, cfg.n_obs_steps)
    return CalibrationSet(images, state, task_of_row[rows], source=str(data.root))


def synthetic_calibration(cfg, input_size: int, windows: int = 32, seed: int = 0):
    """Random frames and states: ranges for timing only (``capfloor bench`` of a preset), not for
    actions anyone should run."""
    from minerva_models.onnx_quantize import CalibrationSet

    rng = np.random.default_rng(seed)
    t, v = cfg.n_obs_steps, cfg.n_views
    images = rng.integers(0, 256, (windows, t, v, 3, input_size, input_size), dtype=np.uint8)
    state = rng.normal(size=(windows, t, cfg.state_dim)).astype(np.float32)
    return CalibrationSet(
        images, state, rng.integers(0, cfg.n_tasks, windows), source="synthetic (timing only)"
    )


def export_onnx_int8(
    checkpoint: str | Path,
    out: str | Path,
    calib_demos: str | Path | None = None,
    calib_frames: int = DEFAULT_CALIB_FRAMES,
) -> Path:
    """Export ``checkpoint`` to fp32 ONNX, then write its int8 version into ``out``."""
    from capfloor.deploy.onnx import export_onnx
    from minerva_models.onnx_quantize import quantize_export

    path = Path(checkpoint)
    if not path.is_dir():
        raise CapfloorError(
            f"checkpoint {str(path)!r} is not a directory (pass a checkpoint dir written by `capfloor train`)"
        )
    calibration = calibration_from_demos(path, calib_demos, calib_frames)  # fails before the slow export
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".export-fp32-", dir=out.parent))
    try:
        fp32 = export_onnx(path, tmp / "onnx")
        return quantize_export(fp32, out, calibration)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
