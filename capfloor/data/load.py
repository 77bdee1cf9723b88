"""Demonstrations for training: a LeRobot v3 dataset as arrays (:func:`load_demos` -> :class:`DemoData`).

Where each part lives:

- :mod:`capfloor.common.dataset_root`: finding the dataset (a root or a cached repo id);
- :mod:`capfloor.data.source`: matching its views and task strings to the task set;
- :mod:`capfloor.data.frames`: the frame cache, every video frame decoded once at the model's
  resolution into a memory-mapped uint8 array;
- :mod:`capfloor.data.batches`: training windows (:class:`WindowSampler`) and their background
  assembly (:class:`Prefetcher`);
- here: reading the dataset's arrays, its normalisation stats and the frame cache into :class:`DemoData`.

Example (``WindowSampler`` from :mod:`capfloor.data.batches`)::

    data = load_demos("data/tabletop", taskset, image_size=72)
    sampler = WindowSampler(data, n_obs_steps=2, chunk_size=16, batch_size=128, seed=0)
    batch = sampler.batch(step=0)      # numpy arrays, keys as in minerva_models' compute_loss
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from capfloor.common.dataset_root import resolve_dataset_root
from capfloor.common.errors import CapfloorError
from capfloor.data.frames import open_frame_cache
from capfloor.data.source import match_tasks, resolve_views
from capfloor.tasksets.base import ACTION, OBS_STATE, TaskSet

__all__ = ["DemoData", "load_demos"]


@dataclass
class DemoData:
    """A dataset's frames (memory-mapped) and low-dimensional arrays, one row per frame.

    Attributes:
        frames: uint8 ``(N, V, 3, S, S)``, views in :attr:`views` order, at ``image_size`` S.
        state / action: float32 ``(N, state_dim)`` / ``(N, action_dim)``, raw (not normalised).
        task_id: int64 ``(N,)`` task-set task ids.
        episode_start / episode_end: int64 ``(N,)`` row of the episode's first frame / one past its last.
        frame_index: int64 ``(N,)`` index of the frame inside its episode.
        stats: ``{"observation.state": {"mean", "std"}, "action": {"min", "max"}}`` lists, from the
            dataset's ``meta/stats.json``.
        views: our view names, in the model's order.
        view_keys: ``{our view: dataset image key}``.
        data_resolution: the dataset's camera resolution (pixels, square).
        image_size: resolution of :attr:`frames`.
        fps: dataset control frequency.
        root: dataset root.
        n_episodes: number of episodes.
    """

    frames: np.ndarray
    state: np.ndarray
    action: np.ndarray
    task_id: np.ndarray
    episode_start: np.ndarray
    episode_end: np.ndarray
    frame_index: np.ndarray
    stats: dict[str, dict[str, list[float]]]
    views: tuple[str, ...]
    view_keys: dict[str, str]
    data_resolution: int
    image_size: int
    fps: int
    root: Path
    n_episodes: int
    tasks_present: list[int] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.state)

    @property
    def progress(self) -> np.ndarray:
        """float32 ``(N,)``: ``frame_index / (episode_length - 1)``, 0 for one-frame episodes."""
        length = self.episode_end - self.episode_start
        return (self.frame_index / np.maximum(length - 1, 1)).astype(np.float32)


def _open_lerobot(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = json.loads((root / "meta" / "info.json").read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise CapfloorError(
            f"dataset {root} is LeRobot {version or 'unknown version'}, capfloor reads v3 "
            "(convert it with lerobot's convert_dataset_v21_to_v30)"
        )
    if not any((root / "data").rglob("*.parquet")):
        raise CapfloorError(
            f"dataset {root} has no data files (was `finalize()` called when it was written?)"
        )
    return LeRobotDataset(root.name, root=root, video_backend="pyav"), info


def load_demos(
    dataset: str | Path,
    taskset: TaskSet,
    image_size: int,
    view_map: Mapping[str, str] | None = None,
    progress: bool = True,
    crop_size: int | None = None,
) -> DemoData:
    """Read a LeRobot v3 dataset for training on ``taskset`` at ``image_size``.

    Builds the frame cache on first use (with a progress bar) and memory-maps it afterwards; a second
    process waiting on the same cache blocks until the first finishes, then reuses it.

    Args:
        crop_size: the model's crop; a dataset whose frames are smaller is refused (the model would
            look at upsampled pixels, almost surely a model config meant for another task set).

    Raises:
        CapfloorError: missing dataset, task strings the task set does not know, views it cannot map,
            state/action sizes that differ from the task set's, or frames smaller than ``crop_size``.
    """
    root = resolve_dataset_root(dataset)
    ds, info = _open_lerobot(root)
    meta = ds.meta
    view_keys = resolve_views(meta.camera_keys, taskset.views, view_map)
    _check_dims(meta, root, taskset)
    data_resolution = _view_resolution(meta, view_keys, taskset.views, crop_size)
    columns = _columns(ds)
    n = len(columns["index"])
    row_of_index = {int(i): r for r, i in enumerate(columns["index"])}

    dataset_tasks = [str(t) for t in meta.tasks.sort_values("task_index").index]
    task_map = match_tasks(dataset_tasks, taskset)
    task_id = np.array([task_map[int(t)] for t in columns["task_index"]], dtype=np.int64)
    episode_start, episode_end, n_episodes = _episode_bounds(columns["episode_index"])

    frames = open_frame_cache(
        ds, root, info, {v: view_keys[v] for v in taskset.views}, row_of_index, n, image_size, progress
    )

    return DemoData(
        frames=frames,
        state=columns[OBS_STATE].astype(np.float32).reshape(n, -1),
        action=columns[ACTION].astype(np.float32).reshape(n, -1),
        task_id=task_id,
        episode_start=episode_start,
        episode_end=episode_end,
        frame_index=(np.arange(n) - episode_start).astype(np.int64),
        stats=_normalization_stats(meta.stats, columns),
        views=tuple(taskset.views),
        view_keys={v: view_keys[v] for v in taskset.views},
        data_resolution=int(data_resolution),
        image_size=image_size,
        fps=int(meta.fps),
        root=root,
        n_episodes=n_episodes,
        tasks_present=sorted(set(task_map.values())),
    )


def _check_dims(meta, root: Path, taskset: TaskSet) -> None:
    """The dataset has the task set's state and action features, of the task set's sizes."""
    for key, want in ((OBS_STATE, taskset.state_dim), (ACTION, taskset.action_dim)):
        if key not in meta.features:
            raise CapfloorError(
                f"dataset {root} has no {key!r} feature (it is not a demo dataset for {taskset.name!r})"
            )
        have = int(np.prod(meta.features[key]["shape"]))
        if have != want:
            raise CapfloorError(
                f"dataset {key} has {have} dims, task set {taskset.name!r} uses {want} "
                "(use demos of this task set)"
            )


def _view_resolution(meta, view_keys: Mapping[str, str], views, crop_size: int | None) -> int:
    """The pixels of the dataset's views, which must be square, of one size and no smaller than the crop.

    A view's shape is ``(H, W, 3)`` or ``(3, H, W)``."""
    shapes = {tuple(meta.features[view_keys[v]]["shape"]) for v in views}
    sizes = {s[0] if s[-1] == 3 else s[-1] for s in shapes}
    if len(sizes) != 1 or any(
        (s[0] if s[-1] == 3 else s[-2]) != (s[1] if s[-1] == 3 else s[-1]) for s in shapes
    ):
        raise CapfloorError(
            f"dataset views have shapes {sorted(shapes)}; capfloor needs square views of one size"
        )
    data_resolution = sizes.pop()
    if crop_size is not None and crop_size > data_resolution:
        raise CapfloorError(
            f"model crops {crop_size} px but dataset images are {data_resolution} px (use a model config for "
            f"{data_resolution} px images, e.g. a preset, which takes its sizes from the dataset's)"
        )
    return data_resolution


def _columns(ds) -> dict[str, np.ndarray]:
    """The dataset's low-dimensional columns as numpy arrays, rows sorted by the global frame ``index``."""
    columns = ds.hf_dataset.with_format(
        "numpy", columns=[OBS_STATE, ACTION, "episode_index", "frame_index", "index", "task_index"]
    )[:]
    order = np.argsort(columns["index"], kind="stable")
    return {k: np.asarray(v)[order] for k, v in columns.items()}


def _episode_bounds(episode: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``(episode_start, episode_end, n_episodes)``: each row's episode's first row and one past its
    last (int64 ``(N,)``), for rows grouped by episode."""
    boundaries = np.flatnonzero(np.diff(episode) != 0) + 1
    starts = np.concatenate([[0], boundaries])
    ends = np.concatenate([boundaries, [len(episode)]])
    lengths = ends - starts
    return np.repeat(starts, lengths).astype(np.int64), np.repeat(ends, lengths).astype(np.int64), len(starts)


def _normalization_stats(
    stats: Mapping | None, columns: Mapping[str, np.ndarray]
) -> dict[str, dict[str, list[float]]]:
    """State mean/std and action min/max from ``meta/stats.json``; computed from the data if absent."""
    stats = stats or {}

    def get(key: str, name: str) -> list[float]:
        value = stats.get(key, {}).get(name)
        if value is None:
            array = columns[key].reshape(len(columns[key]), -1).astype(np.float64)
            value = {"mean": array.mean(0), "std": array.std(0), "min": array.min(0), "max": array.max(0)}[
                name
            ]
        return [float(x) for x in np.asarray(value, dtype=np.float64).reshape(-1)]

    return {
        OBS_STATE: {"mean": get(OBS_STATE, "mean"), "std": get(OBS_STATE, "std")},
        ACTION: {"min": get(ACTION, "min"), "max": get(ACTION, "max")},
    }
