"""Demonstrations for training: a LeRobot v3 dataset as arrays, and cheap batches of training windows.

Decoding one video frame costs 30-90 ms here, far more than a small model's training step, so the
video is decoded once into a frame cache: one uint8 memory-mapped array ``(N, V, 3, S, S)`` holding
every frame of every view at the model's ``image_size`` S. The cache is keyed by the dataset's
fingerprint, the resolution and the view order, lives under ``$CAPFLOOR_CACHE`` (default
``~/.cache/capfloor/frames``) and is reused by every later training run and process.

A training sample is a window around frame ``t`` of an episode (lerobot's ``delta_timestamps``
semantics, computed with numpy fancy indexing instead of per-item decoding):

- observations ``t - n_obs_steps + 1 .. t``, clamped to the episode's first frame;
- actions ``t .. t + chunk_size - 1``; steps past the episode's end repeat its last action and are
  marked in ``action_is_pad``;
- ``progress = frame_index / (episode_length - 1)`` for the auxiliary progress head.

Example::

    data = load_demos("data/tabletop", taskset, image_size=72)
    sampler = WindowSampler(data, n_obs_steps=2, chunk_size=16, batch_size=128, seed=0)
    batch = sampler.batch(step=0)      # numpy arrays, keys as in minerva_models' compute_loss
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import queue
import re
import threading
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from capfloor.errors import CapfloorError
from capfloor.tasksets.base import ACTION, OBS_IMAGES, OBS_STATE, TaskSet

__all__ = [
    "VIEW_ALIASES",
    "DemoData",
    "WindowSampler",
    "Prefetcher",
    "load_demos",
    "resolve_dataset_root",
    "cached_repo_root",
    "looks_like_repo_id",
    "resolve_views",
    "match_tasks",
    "normalize_instruction",
    "frame_cache_dir",
]

# Names other LeRobot datasets use for our two views. lerobot/libero (and our task sets) use
# image / wrist_image; the HuggingFaceVLA conversions use image / image2; raw LIBERO HDF5 names are
# agentview_image / robot0_eye_in_hand_image.
VIEW_ALIASES: dict[str, tuple[str, ...]] = {
    "image": ("image", "agentview_image", "agentview", "agentview_rgb", "front", "main", "top"),
    "wrist_image": (
        "wrist_image",
        "image2",
        "wrist",
        "eye_in_hand",
        "eye_in_hand_image",
        "eye_in_hand_rgb",
        "robot0_eye_in_hand_image",
        "hand",
    ),
}

_CACHE_FORMAT = 1


def normalize_instruction(text: str) -> str:
    """Task strings compare case- and whitespace-insensitively (trailing full stops ignored)."""
    return re.sub(r"\s+", " ", text).strip().rstrip(".").lower()


def resolve_dataset_root(dataset: str | Path) -> Path:
    """A local dataset root, or a repo id already downloaded to the lerobot or Hugging Face cache.

    Never downloads: capfloor runs offline, so a dataset that is not on disk is a user error. A repo
    id is looked up where lerobot's ``LeRobotDataset(repo_id)`` downloads it (``$HF_LEROBOT_HOME/<repo
    id>``), then in the hub cache that ``huggingface-cli download REPO --repo-type dataset`` fills,
    through huggingface_hub's own offline lookup (the snapshot ``refs/main`` names, under
    ``$HF_HUB_CACHE`` or ``$HF_HOME/hub``).
    """
    path = Path(dataset).expanduser()
    if (path / "meta" / "capfloor_demos.partial").exists():
        raise CapfloorError(
            f"dataset {str(path)!r} is a demo recording that was cut off (record it again with "
            "`capfloor demos ... --overwrite`)"
        )
    if (path / "meta" / "info.json").is_file():
        return path
    cached = cached_repo_root(str(dataset)) if looks_like_repo_id(str(dataset)) else None
    if cached is not None:
        return cached
    raise CapfloorError(
        f"dataset {str(dataset)!r} not found (pass a LeRobot v3 dataset root, a repo id already in the "
        "Hugging Face cache, or write demos first with `capfloor demos`)"
    )


def looks_like_repo_id(dataset: str) -> bool:
    """``owner/name`` (which a relative path such as ``data/tabletop`` also is)."""
    return re.fullmatch(r"[\w.-]+/[\w.-]+", dataset) is not None


def cached_repo_root(repo_id: str) -> Path | None:
    """The root of dataset ``repo_id`` in the lerobot or Hugging Face cache, or None; never downloads."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HFValidationError, LocalEntryNotFoundError
    from lerobot.utils.constants import HF_LEROBOT_HOME

    candidates = [Path(HF_LEROBOT_HOME) / repo_id]
    try:
        candidates.append(Path(snapshot_download(repo_id, repo_type="dataset", local_files_only=True)))
    except (LocalEntryNotFoundError, HFValidationError):
        pass
    return next((c for c in candidates if (c / "meta" / "info.json").is_file()), None)


def resolve_views(
    dataset_keys: Sequence[str], views: Sequence[str], view_map: Mapping[str, str] | None = None
) -> dict[str, str]:
    """Map each of our ``views`` to one of the dataset's image keys.

    Args:
        dataset_keys: the dataset's camera keys (``observation.images.<name>``).
        views: the task set's (and the model's) views, in order.
        view_map: explicit ``{dataset key or name: our view}``; otherwise names are matched through
            :data:`VIEW_ALIASES`.

    Returns:
        ``{our view: dataset key}``.
    """
    short = {key.removeprefix(f"{OBS_IMAGES}."): key for key in dataset_keys}
    resolved: dict[str, str] = {}
    if view_map:
        for source, view in view_map.items():
            key = source if source in dataset_keys else short.get(source)
            if key is None:
                raise CapfloorError(
                    f"view_map names dataset view {source!r}, which the dataset lacks "
                    f"(its views: {', '.join(short)})"
                )
            if view not in views:
                raise CapfloorError(
                    f"view_map maps to {view!r}, not one of the task set's views {list(views)}"
                )
            resolved[view] = key
    for view in views:
        if view in resolved:
            continue
        for alias in VIEW_ALIASES.get(view, (view,)):
            if alias in short and short[alias] not in resolved.values():
                resolved[view] = short[alias]
                break
    missing = [view for view in views if view not in resolved]
    if missing:
        raise CapfloorError(
            f"dataset views {list(short)} do not provide {missing} "
            "(pass a view map, e.g. --view-map 'agentview_image=image,wrist=wrist_image')"
        )
    return resolved


def match_tasks(dataset_tasks: Sequence[str], taskset: TaskSet) -> dict[int, int]:
    """``{dataset task_index: task-set task_id}`` by instruction (case/whitespace-insensitive).

    Raises:
        CapfloorError: naming every dataset task string the task set does not know.
    """
    by_text: dict[str, int] = {}
    for task in taskset.tasks:
        by_text.setdefault(normalize_instruction(task.instruction), task.task_id)
    mapping: dict[int, int] = {}
    unmatched: list[str] = []
    for index, text in enumerate(dataset_tasks):
        task_id = by_text.get(normalize_instruction(text))
        if task_id is None:
            unmatched.append(text)
        else:
            mapping[index] = task_id
    if unmatched:
        shown = "; ".join(repr(t) for t in unmatched[:5]) + (
            f" and {len(unmatched) - 5} more" if len(unmatched) > 5 else ""
        )
        raise CapfloorError(
            f"dataset tasks not in task set {taskset.name!r}: {shown} "
            "(train on demos of this task set, or pass the matching --tasks)"
        )
    return mapping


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


def frame_cache_dir() -> Path:
    """Where frame caches live: ``$CAPFLOOR_CACHE`` or ``~/.cache/capfloor/frames``."""
    return Path(os.environ.get("CAPFLOOR_CACHE", "~/.cache/capfloor/frames")).expanduser()


def _fingerprint(root: Path, info: dict, view_keys: Sequence[str], image_size: int) -> str:
    """Changes whenever the dataset's contents, the resolution or the view order change."""
    digest = hashlib.sha256()
    digest.update(str(root.resolve()).encode())
    digest.update(json.dumps(info, sort_keys=True, default=str).encode())
    digest.update(json.dumps([list(view_keys), image_size, _CACHE_FORMAT]).encode())
    for sub in ("videos", "data", "meta/episodes"):
        base = root / sub
        if base.is_dir():
            for path in sorted(base.rglob("*")):
                if path.is_file():
                    st = path.stat()
                    digest.update(f"{path.relative_to(root)}:{st.st_size}:{st.st_mtime_ns}".encode())
    return digest.hexdigest()[:16]


def _resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 ``(B, H, W, 3)`` -> uint8 ``(B, 3, size, size)``, bilinear with antialiasing (as torch does)."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2)  # (B, 3, H, W)
    if x.shape[-1] != size or x.shape[-2] != size:
        x = F.interpolate(x.float(), size=(size, size), mode="bilinear", antialias=True, align_corners=False)
        x = x.round_().clamp_(0, 255).to(torch.uint8)
    return x.numpy()


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

    from capfloor.progress import Progress

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not enabled,
        transient=False,
    )


def _decode_video_file(
    path: Path,
    episodes: list[tuple[float, int, int]],
    fps: int,
    out: np.ndarray,
    view: int,
    image_size: int,
    filled: np.ndarray,
    advance,
) -> None:
    """Decode one mp4 sequentially; write each frame of each listed episode into ``out[row, view]``.

    ``episodes`` holds ``(from_timestamp, first_row, length)`` of the episodes stored in the file.
    """
    import av

    episodes = sorted(episodes)
    starts = np.array([e[0] for e in episodes])
    pending: list[tuple[int, np.ndarray]] = []

    def flush() -> None:
        rows = np.array([r for r, _ in pending])
        out[rows, view] = _resize_frames(np.stack([f for _, f in pending]), image_size)
        filled[rows, view] = True
        advance(len(rows))
        pending.clear()

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for frame in container.decode(stream):
            if frame.time is None:
                continue
            t = float(frame.time)
            e = int(np.searchsorted(starts, t + 0.25 / fps, side="right")) - 1
            if e < 0:
                continue
            start, first_row, length = episodes[e]
            k = round((t - start) * fps)
            if 0 <= k < length:
                pending.append((first_row + k, frame.to_ndarray(format="rgb24")))
                if len(pending) >= 256:
                    flush()
    if pending:
        flush()


def _build_cache(
    ds,
    view_keys: dict[str, str],
    row_of_index: dict[int, int],
    n_rows: int,
    image_size: int,
    path: Path,
    progress: bool,
) -> None:
    """Decode every view of every episode into ``path`` (a raw uint8 ``(N, V, 3, S, S)`` array)."""
    meta = ds.meta
    fps = int(meta.fps)
    views = list(view_keys)
    out = np.lib.format.open_memmap(
        path, mode="w+", dtype=np.uint8, shape=(n_rows, len(views), 3, image_size, image_size)
    )
    filled = np.zeros((n_rows, len(views)), dtype=bool)
    episodes = meta.episodes.with_format(None)[:]
    with _progress(progress) as bar:
        job = bar.add_task(f"decoding frames -> {image_size}px cache", total=n_rows * len(views))

        def advance(n: int) -> None:
            bar.advance(job, n)

        for v, view in enumerate(views):
            key = view_keys[view]
            if meta.features[key]["dtype"] == "video":
                files: dict[Path, list[tuple[float, int, int]]] = {}
                for i in range(len(episodes["episode_index"])):
                    video = Path(
                        meta.video_path.format(
                            video_key=key,
                            chunk_index=episodes[f"videos/{key}/chunk_index"][i],
                            file_index=episodes[f"videos/{key}/file_index"][i],
                        )
                    )
                    first_row = row_of_index[int(episodes["dataset_from_index"][i])]
                    files.setdefault(video, []).append(
                        (
                            float(episodes[f"videos/{key}/from_timestamp"][i]),
                            first_row,
                            int(episodes["length"][i]),
                        )
                    )
                for video, eps in files.items():
                    if not (ds.root / video).is_file():
                        raise CapfloorError(
                            f"video {ds.root / video} is missing (re-download or regenerate the dataset)"
                        )
                    _decode_video_file(ds.root / video, eps, fps, out, v, image_size, filled, advance)
            else:  # images stored in the parquet files (dtype "image")
                column = ds.hf_dataset.with_format(None)
                for start in range(0, n_rows, 256):
                    batch = column[start : start + 256]
                    imgs = np.stack([np.asarray(img.convert("RGB")) for img in batch[key]])
                    rows = np.array([row_of_index[int(i)] for i in batch["index"]])
                    out[rows, v] = _resize_frames(imgs, image_size)
                    filled[rows, v] = True
                    advance(len(rows))
    if not filled.all():
        rows, cols = np.nonzero(~filled)
        raise CapfloorError(
            f"{len(rows)} frames of view {views[cols[0]]!r} could not be decoded (first at row {rows[0]}; "
            "the dataset's videos do not match its metadata, regenerate it)"
        )
    out.flush()
    del out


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
    shapes = {tuple(meta.features[view_keys[v]]["shape"]) for v in taskset.views}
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
            f"{data_resolution} px images, e.g. a preset, which takes its sizes from the task set)"
        )

    columns = ds.hf_dataset.with_format(
        "numpy", columns=[OBS_STATE, ACTION, "episode_index", "frame_index", "index", "task_index"]
    )[:]
    order = np.argsort(columns["index"], kind="stable")
    columns = {k: np.asarray(v)[order] for k, v in columns.items()}
    n = len(order)
    row_of_index = {int(i): r for r, i in enumerate(columns["index"])}

    dataset_tasks = [str(t) for t in meta.tasks.sort_values("task_index").index]
    task_map = match_tasks(dataset_tasks, taskset)
    task_id = np.array([task_map[int(t)] for t in columns["task_index"]], dtype=np.int64)

    episode = columns["episode_index"]
    boundaries = np.flatnonzero(np.diff(episode) != 0) + 1
    starts = np.concatenate([[0], boundaries])
    ends = np.concatenate([boundaries, [n]])
    lengths = ends - starts
    episode_start = np.repeat(starts, lengths).astype(np.int64)
    episode_end = np.repeat(ends, lengths).astype(np.int64)
    frame_index = (np.arange(n) - episode_start).astype(np.int64)

    cache_key = _fingerprint(root, info, [view_keys[v] for v in taskset.views], image_size)
    cache = frame_cache_dir() / f"{re.sub(r'[^A-Za-z0-9_.-]', '_', root.name)}-{image_size}px-{cache_key}"
    cache.mkdir(parents=True, exist_ok=True)
    frames_path = cache / "frames.npy"
    with open(cache / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (cache / "done.json").is_file():
            tmp = cache / "frames.tmp.npy"
            _build_cache(
                ds, {v: view_keys[v] for v in taskset.views}, row_of_index, n, image_size, tmp, progress
            )
            tmp.rename(frames_path)
            (cache / "done.json").write_text(
                json.dumps({"root": str(root), "rows": n, "image_size": image_size})
            )
    frames = np.load(frames_path, mmap_mode="r")
    if frames.shape[0] != n:
        raise CapfloorError(f"frame cache {cache} is stale (delete it and rerun)")

    return DemoData(
        frames=frames,
        state=columns[OBS_STATE].astype(np.float32).reshape(n, -1),
        action=columns[ACTION].astype(np.float32).reshape(n, -1),
        task_id=task_id,
        episode_start=episode_start,
        episode_end=episode_end,
        frame_index=frame_index,
        stats=_normalization_stats(meta.stats, columns),
        views=tuple(taskset.views),
        view_keys={v: view_keys[v] for v in taskset.views},
        data_resolution=int(data_resolution),
        image_size=image_size,
        fps=int(meta.fps),
        root=root,
        n_episodes=len(starts),
        tasks_present=sorted(set(task_map.values())),
    )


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


class WindowSampler:
    """Random training windows as numpy batches; batch ``step`` is a pure function of ``(seed, step)``.

    Making each batch depend only on the step (not on a sampler's running state) is what lets a
    resumed run, or a prefetch thread running ahead, see exactly the batches an uninterrupted run sees.

    Args:
        data: the demos.
        n_obs_steps: observation history length T.
        chunk_size: action chunk length.
        batch_size: windows per batch B.
        seed: sampling seed.
        frame_weight: optional float ``(N,)`` per-frame loss weight, returned as ``loss_weight``.
    """

    def __init__(
        self,
        data: DemoData,
        n_obs_steps: int,
        chunk_size: int,
        batch_size: int,
        seed: int,
        frame_weight: np.ndarray | None = None,
    ):
        if len(data) == 0:
            raise CapfloorError(f"dataset {data.root} has no frames (write demos first)")
        self.data = data
        self.batch_size = batch_size
        self.seed = seed
        self._obs_offsets = np.arange(-n_obs_steps + 1, 1)  # (T,)
        self._act_offsets = np.arange(chunk_size)  # (H,)
        self._progress = data.progress
        self._weight = None if frame_weight is None else frame_weight.astype(np.float32)

    def indices(self, step: int) -> np.ndarray:
        """Frame rows of batch ``step``, int64 ``(B,)``."""
        rng = np.random.default_rng([self.seed, step])
        return rng.integers(0, len(self.data), size=self.batch_size)

    def batch(self, step: int) -> dict[str, np.ndarray]:
        """The batch for ``step``: keys and shapes as ``MinervaPolicy.compute_loss`` takes them."""
        d = self.data
        rows = self.indices(step)  # (B,)
        start = d.episode_start[rows][:, None]
        end = d.episode_end[rows][:, None]
        obs_rows = np.maximum(rows[:, None] + self._obs_offsets, start)  # (B, T)
        act_rows = rows[:, None] + self._act_offsets  # (B, H)
        is_pad = act_rows >= end
        act_rows = np.minimum(act_rows, end - 1)
        batch = {
            OBS_IMAGES: d.frames[obs_rows.reshape(-1)].reshape(
                *obs_rows.shape, *d.frames.shape[1:]
            ),  # (B,T,V,3,S,S)
            OBS_STATE: d.state[obs_rows],  # (B, T, state_dim)
            ACTION: d.action[act_rows],  # (B, H, action_dim)
            "action_is_pad": is_pad,
            "task_index": d.task_id[rows],
            "progress": self._progress[rows],
        }
        if self._weight is not None:
            batch["loss_weight"] = self._weight[rows]
        return batch


class Prefetcher:
    """Assemble batches ``first_step, first_step + 1, ...`` in a background thread, ``depth`` ahead.

    Batch assembly is numpy copying, which releases the GIL for the bulk memcpy, so it overlaps with
    the training step. Iterate to get ``(step, batch)``; call :meth:`close` (or use ``with``) to stop.
    """

    def __init__(
        self, sampler: WindowSampler, first_step: int, last_step: int, depth: int = 3, transform=None
    ):
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._transform = transform
        self._thread = threading.Thread(
            target=self._run, args=(sampler, first_step, last_step), daemon=True, name="capfloor-prefetch"
        )
        self._thread.start()

    def _run(self, sampler: WindowSampler, first_step: int, last_step: int) -> None:
        try:
            for step in range(first_step, last_step):
                item = sampler.batch(step)
                if self._transform is not None:
                    item = self._transform(item)
                while not self._stop.is_set():
                    try:
                        self._queue.put((step, item), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
            self._queue.put((None, None))
        except BaseException as exc:  # noqa: BLE001 - re-raised in the consumer
            self._queue.put((None, exc))

    def __iter__(self) -> Iterator[tuple[int, dict]]:
        while True:
            step, item = self._queue.get()
            if step is None:
                if item is not None:
                    raise item
                return
            yield step, item

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(queue.Empty):
            while True:
                self._queue.get_nowait()
        self._thread.join(timeout=5)

    def __enter__(self) -> Prefetcher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
