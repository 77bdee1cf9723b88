"""The frame cache: every video frame of a dataset decoded once, at the model's resolution.

Decoding one video frame costs 30-90 ms here, far more than a small model's training step, so the
video is decoded once into a frame cache: one uint8 memory-mapped array ``(N, V, 3, S, S)`` holding
every frame of every view at the model's ``image_size`` S. The cache is keyed by the dataset's
fingerprint, the resolution and the view order, lives under ``$CAPFLOOR_CACHE`` (default
``~/.cache/capfloor/frames``) and is reused by every later training run and process
(:func:`open_frame_cache`).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from capfloor.common.errors import CapfloorError

__all__ = ["frame_cache_dir", "open_frame_cache"]

_CACHE_FORMAT = 1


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

    from capfloor.common.progress import Progress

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


def open_frame_cache(
    ds,
    root: Path,
    info: dict,
    view_keys: dict[str, str],
    row_of_index: dict[int, int],
    n_rows: int,
    image_size: int,
    progress: bool,
) -> np.ndarray:
    """The frames of dataset ``ds``, uint8 ``(N, V, 3, S, S)`` memory-mapped; decoded on first use.

    ``view_keys`` is ``{our view: dataset image key}`` in the model's view order. A second process
    waiting on the same cache blocks until the first finishes, then reuses it.
    """
    cache_key = _fingerprint(root, info, list(view_keys.values()), image_size)
    cache = frame_cache_dir() / f"{re.sub(r'[^A-Za-z0-9_.-]', '_', root.name)}-{image_size}px-{cache_key}"
    cache.mkdir(parents=True, exist_ok=True)
    frames_path = cache / "frames.npy"
    with open(cache / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (cache / "done.json").is_file():
            tmp = cache / "frames.tmp.npy"
            _build_cache(ds, view_keys, row_of_index, n_rows, image_size, tmp, progress)
            tmp.rename(frames_path)
            (cache / "done.json").write_text(
                json.dumps({"root": str(root), "rows": n_rows, "image_size": image_size})
            )
    frames = np.load(frames_path, mmap_mode="r")
    if frames.shape[0] != n_rows:
        raise CapfloorError(f"frame cache {cache} is stale (delete it and rerun)")
    return frames
