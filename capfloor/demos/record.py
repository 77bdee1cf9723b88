"""Demonstrations as a LeRobot v3 dataset: a generic writer and the scripted-expert recorder.

Dataset schema written by :func:`record_demos` (lerobot 0.4.4 ``LeRobotDataset``, video storage):

==============================  =========  ==========================================================
feature                         dtype      shape / meaning
==============================  =========  ==========================================================
``observation.images.image``    video      ``(R, R, 3)`` agent view, R = resolution (64 for tabletop)
``observation.images.wrist_image``  video  ``(R, R, 3)`` wrist view
``observation.state``           float32    ``(8,)`` eef position, eef axis-angle, two finger positions
``action``                      float32    ``(7,)`` in [-1, 1]: delta position, delta rotation, gripper
``task`` (per frame)            string     the task's instruction (``meta/tasks``; ``task_index`` column)
==============================  =========  ==========================================================

This is also the ``lerobot/libero`` schema (same keys, shapes and meanings; its frames are 256 px), so
LIBERO demos written here load wherever that dataset does. A task set's optional ``feature_names``
(``{"observation.state": names, "action": names}``) labels the dimensions; LIBERO's carry that
dataset's names.

Frame ``t`` holds the observation before action ``t``; an episode ends at the step its success
predicate first holds, and only successful episodes are kept. The expert's executed actions are
perturbed by noise (so episodes contain recoveries) while the recorded action is its noise-free label
for the same state. ``fps`` is the task set's control rate (20 for tabletop and LIBERO), so
``delta_timestamps`` in multiples of ``1 / fps`` select the observation history and the action chunk.

A task set can supply its own episodes through ``make_demo_source(task, resolution, noise, seed)``, an
object with ``episode(index) -> frames | None`` and ``close()``: LIBERO's rolls its expert out with the
cameras off and renders only the successful episodes
(:class:`capfloor.tasksets.libero.demo_source.LiberoDemoSource`).

Video: ``libsvtav1`` (lerobot's default) encodes and decodes here through PyAV; read the dataset with
``video_backend="pyav"`` unless torchcodec's FFmpeg libraries are installed.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.base import ACTION, OBS_STATE, TaskSet, image_key

if TYPE_CHECKING:
    from capfloor.configs.study import StudyConfig

__all__ = [
    "DemoSummary",
    "LeRobotWriter",
    "check_video_frames",
    "default_demos_study",
    "demo_features",
    "record_demos",
]

DEFAULT_EPISODES_PER_TASK = 30
MIN_RESOLUTION = 8  # camera pixels
DEFAULT_NOISE = 0.1
DEFAULT_VCODEC = "libsvtav1"
_UNBOUNDED_QUEUE = 10**9  # queue.Queue allocates per item, so this only removes the bound


def demo_features(
    views: tuple[str, ...], resolution: int, state_dim: int, action_dim: int, names: dict | None = None
) -> dict:
    """The LeRobot ``features`` dict for the schema above (one video stream per view); ``names``: the
    task set's ``feature_names``, if any."""
    features: dict[str, dict] = {}
    for view in views:
        features[image_key(view)] = {
            "dtype": "video",
            "shape": (resolution, resolution, 3),
            "names": ["height", "width", "channels"],
        }
    names = names or {}
    features[OBS_STATE] = {"dtype": "float32", "shape": (state_dim,), "names": names.get(OBS_STATE)}
    features[ACTION] = {"dtype": "float32", "shape": (action_dim,), "names": names.get(ACTION)}
    return features


class LeRobotWriter:
    """Writes whole episodes into a new LeRobot v3 dataset at ``root``; call :meth:`finalize` at the end.

    Works for any task set: frames are dicts with the keys of ``features`` (images uint8 ``(H, W, 3)``).

    Args:
        root: dataset directory; must not exist unless ``overwrite`` (then it is replaced).
        fps: frames per second (the control rate).
        features: LeRobot features, e.g. from :func:`demo_features`.
        repo_id: the dataset's name in its metadata (nothing is pushed anywhere).
        vcodec: video codec for lerobot's encoder (``libsvtav1``, ``h264``, ``hevc``).
        overwrite: replace an existing ``root``.
    """

    def __init__(
        self,
        root: str | Path,
        fps: int,
        features: dict,
        repo_id: str = "capfloor/demos",
        vcodec: str = DEFAULT_VCODEC,
        overwrite: bool = False,
    ):
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        small = [k for k, f in features.items() if f["dtype"] == "video" and min(f["shape"][:2]) < 32]
        if small and vcodec == "libsvtav1":
            # SVT-AV1 aborts the whole process (SIGFPE) on 16 px frames; 32 px and up encode fine.
            raise CapfloorError(
                f"{small[0]} frames must be at least 32 px for libsvtav1 (raise the resolution)"
            )
        root = Path(root)
        if root.exists() and any(root.iterdir()):
            if not overwrite:
                raise CapfloorError(
                    f"{root} already exists and is not empty (pick another --out or pass --overwrite)"
                )
            shutil.rmtree(root)
        elif root.exists():
            root.rmdir()
        self.root = root
        self.features = features
        self._finalized = False
        with _quiet_lerobot():
            self.dataset = LeRobotDataset.create(
                repo_id=repo_id,
                fps=fps,
                features=features,
                root=root,
                use_videos=True,
                vcodec=vcodec,
                video_backend="pyav",
                streaming_encoding=True,
                # lerobot's streaming encoder silently drops a frame whenever its queue is full for
                # 0.1 s (it is built for live cameras). We feed whole episodes at once, so on a busy
                # machine a bounded queue loses frames and the videos no longer match the parquet rows.
                encoder_queue_maxsize=_UNBOUNDED_QUEUE,
            )

    def add_episode(self, frames: list[dict[str, np.ndarray]], task: str) -> None:
        """Append one episode: ``frames[t]`` maps each feature key to its value at step ``t``."""
        if not frames:
            raise ValueError("an episode needs at least one frame")
        with _quiet_lerobot():
            for frame in frames:
                self.dataset.add_frame({**{k: frame[k] for k in self.features}, "task": task})
            self.dataset.save_episode()
        dropped = _dropped_frames(self.dataset)
        if dropped:
            raise RuntimeError(
                f"lerobot's video encoder dropped {dropped} frame(s) of episode {self.episodes - 1}"
            )

    @property
    def episodes(self) -> int:
        """Episodes written so far."""
        return self.dataset.meta.total_episodes

    def finalize(self) -> None:
        """Close the parquet writers and the encoder (without this the dataset does not load), then
        check that every video holds exactly as many frames as the episodes stored in it."""
        if not self._finalized:
            with _quiet_lerobot():
                self.dataset.finalize()
            self._finalized = True
            check_video_frames(self.root)

    def __enter__(self) -> LeRobotWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.finalize()


def _dropped_frames(dataset) -> int:
    """Frames lerobot's streaming encoder dropped from the episode it last saved.

    lerobot 0.4.4 has no public count: it logs each drop as a warning (which :func:`_quiet_lerobot`
    hides) and keeps the count in ``LeRobotDataset._streaming_encoder._dropped_frames``, reset when an
    episode starts. This is the one place that reads those private names; if a lerobot release renames
    them it fails, naming the version, rather than let the check pass in silence.
    :func:`check_video_frames` checks the same thing publicly, but only once the dataset is finalized.
    """
    try:
        counts = dataset._streaming_encoder._dropped_frames
    except AttributeError as exc:
        from importlib.metadata import version

        raise CapfloorError(
            f"lerobot {version('lerobot')} no longer keeps its streaming encoder's dropped-frame count "
            f"where capfloor reads it ({exc}; capfloor is tested with lerobot 0.4.4)"
        ) from exc
    return sum(counts.values())


def check_video_frames(root: str | Path) -> None:
    """Raise :class:`CapfloorError` if a video file's frame count differs from its episodes' lengths.

    Reads only the mp4 headers (``nb_frames``), not the pixels.
    """
    import av
    import pandas as pd

    root = Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    parts = [pd.read_parquet(p) for p in sorted((root / "meta" / "episodes").rglob("*.parquet"))]
    if not parts:
        return  # no episode was written, so there is no video to check
    episodes = pd.concat(parts)
    for key, feature in info["features"].items():
        if feature["dtype"] != "video":
            continue
        by_file = episodes.groupby([f"videos/{key}/chunk_index", f"videos/{key}/file_index"])["length"].sum()
        for (chunk, file), want in by_file.items():
            path = root / info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
            with av.open(str(path)) as container:
                got = container.streams.video[0].frames
            if got != want:
                raise CapfloorError(
                    f"{path} holds {got} frames but its episodes have {want} (the dataset is corrupt: "
                    "write it again)"
                )


@contextlib.contextmanager
def _quiet_lerobot():
    """lerobot, datasets, SVT-AV1 and libav each log per episode; keep the progress bar readable."""
    import av
    import datasets

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 reads it when an encoder starts: errors only
    av.logging.set_libav_level(av.logging.ERROR)  # lerobot restores the stderr callback after each video
    datasets.disable_progress_bars()
    logger = logging.getLogger()
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


@dataclass
class DemoSummary:
    """What :func:`record_demos` wrote (also saved as ``meta/capfloor_demos.json`` in the dataset)."""

    root: str
    taskset: str
    episodes: int
    frames: int
    attempts: int
    per_task: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    taskset_version: int = 1


def _reset_demo(env, index: int):
    reset_demo = getattr(env, "reset_demo", None)
    return reset_demo(index) if reset_demo is not None else env.reset(index)


class _ExpertRollouts:
    """The default demo source: the expert steps the task's (rendering) env and every frame is kept."""

    def __init__(self, taskset: TaskSet, task, resolution: int, noise: float, seed: int):
        self.env = taskset.make_env(task, resolution=resolution)
        self.expert = taskset.make_expert(self.env, noise=noise, seed=seed)
        self.max_steps = task.max_steps

    def episode(self, index: int) -> list[dict] | None:
        return _rollout(self.env, self.expert, self.max_steps, _reset_demo(self.env, index))

    def close(self) -> None:
        self.env.close()


def _demo_source(taskset: TaskSet, task, resolution: int, noise: float):
    if taskset.make_demo_source is not None:
        return taskset.make_demo_source(task, resolution=resolution, noise=noise, seed=task.task_id)
    return _ExpertRollouts(taskset, task, resolution, noise, seed=task.task_id)


def check_episodes_per_task(episodes_per_task: int) -> None:
    if isinstance(episodes_per_task, bool) or not isinstance(episodes_per_task, int) or episodes_per_task < 1:
        raise CapfloorError(f"--episodes-per-task must be an integer >= 1, got {episodes_per_task!r}")


def demo_resolution(taskset, resolution: int | None) -> int:
    """The camera pixels demos are recorded at: ``resolution``, or the task set's own when None."""
    if resolution is None:
        return taskset.resolution
    if isinstance(resolution, bool) or not isinstance(resolution, int) or resolution < MIN_RESOLUTION:
        raise CapfloorError(
            f"--resolution must be an integer >= {MIN_RESOLUTION} pixels, got {resolution!r} "
            f"(leave it out for the task set's {taskset.resolution})"
        )
    return resolution


def record_demos(
    taskset: TaskSet,
    out: str | Path,
    episodes_per_task: int = DEFAULT_EPISODES_PER_TASK,
    resolution: int | None = None,
    noise: float = DEFAULT_NOISE,
    max_attempts_per_episode: int = 3,
    vcodec: str = DEFAULT_VCODEC,
    overwrite: bool = False,
    progress: bool = True,
    on_episode=None,
) -> DemoSummary:
    """Roll out ``taskset``'s scripted expert on demo init states and write the successful episodes.

    The env's ``reset_demo(i)`` (when it has one) gives init states disjoint from the evaluation ones.
    ``on_episode()`` is called after each kept episode (a parent process's progress bar).
    """
    if taskset.make_expert is None and taskset.make_demo_source is None:
        raise CapfloorError(f"task set {taskset.name!r} has no scripted expert (record demos another way)")
    check_episodes_per_task(episodes_per_task)
    resolution = demo_resolution(taskset, resolution)
    features = demo_features(
        taskset.views,
        resolution,
        taskset.state_dim,
        taskset.action_dim,
        taskset.feature_names,
    )
    started = time.perf_counter()
    summary = DemoSummary(
        root=str(out),
        taskset=taskset.name,
        episodes=0,
        frames=0,
        attempts=0,
        taskset_version=taskset.version,
    )
    writer = LeRobotWriter(
        out, taskset.fps, features, repo_id=f"capfloor/{taskset.name}", vcodec=vcodec, overwrite=overwrite
    )
    partial = Path(out) / "meta" / "capfloor_demos.partial"  # removed once the recording is complete
    partial.parent.mkdir(parents=True, exist_ok=True)
    partial.touch()
    with writer, _demos_bar(progress) as bar:
        job = bar.add_task("demos", total=episodes_per_task * len(taskset.tasks), name="", rate="")

        def kept_one(task) -> None:
            bar.update(job, advance=1, name=task.name, rate=f"{summary.episodes}/{summary.attempts} ok")
            if on_episode is not None:
                on_episode()

        for task in taskset.tasks:
            source = _demo_source(taskset, task, resolution, noise)
            try:
                kept = _record_task(
                    source, task, writer, summary, episodes_per_task, max_attempts_per_episode, kept_one
                )
            finally:
                source.close()
            summary.per_task[task.name] = kept
    summary.seconds = time.perf_counter() - started
    (Path(out) / "meta" / "capfloor_demos.json").write_text(json.dumps(asdict(summary), indent=2))
    partial.unlink()
    return summary


def _demos_bar(progress: bool):
    """The recording's progress bar: the task being recorded, episodes kept, the success rate so far."""
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

    from capfloor.common.progress import Progress

    columns = (
        TextColumn("[bold]demos[/] {task.fields[name]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
    )
    return Progress(*columns, disable=not progress, transient=False)


def _record_task(
    source, task, writer: LeRobotWriter, summary: DemoSummary, episodes: int, max_attempts: int, kept_one
) -> int:
    """Write ``episodes`` successful episodes of ``task`` from ``source``, counting into ``summary``;
    ``kept_one(task)`` after each. Returns the episodes kept.

    Raises:
        CapfloorError: the source failed more often than ``max_attempts`` tries per episode allow.
    """
    kept, index = 0, 0
    while kept < episodes:
        if index >= episodes * max_attempts:
            raise CapfloorError(
                f"the expert succeeded on only {kept} of {index} demo episodes of {task.name!r} "
                "(lower --noise or check the task's success predicate)"
            )
        frames = source.episode(index)
        index += 1
        summary.attempts += 1
        if frames is None:
            continue
        writer.add_episode(frames, task.instruction)
        kept += 1
        summary.episodes += 1
        summary.frames += len(frames)
        kept_one(task)
    return kept


def _rollout(env, expert, max_steps: int, obs: dict) -> list[dict] | None:
    """One expert episode; the frames (observation + clean action label) if it succeeded, else None."""
    expert.reset()
    frames = []
    for _ in range(max_steps):
        executed = expert.act(obs)
        label = getattr(expert, "label", executed)
        frames.append({**obs, ACTION: np.asarray(label, dtype=np.float32)})
        obs, success, done = env.step(executed)
        if success:
            return frames
        if done:
            return None
    return None


def default_demos_study(tasks: str, taskset: TaskSet) -> StudyConfig | None:
    """How the task set's default demos (``taskset.dataset``) are recorded on first use: the default
    study of ``tasks`` (the one ``capfloor search --tasks TASKS`` runs) with its ``train.dataset`` set to
    that location, for :func:`ensure_demos`; so ``capfloor train`` and ``capfloor search`` record the
    same demos. None when they are not recorded: no default location, no scripted expert, or a study
    without a ``demos`` section (LIBERO's, whose default is the ``lerobot/libero`` hub dataset)."""
    import dataclasses

    from capfloor.configs.study import resolve_study

    if taskset.dataset is None or taskset.make_expert is None:
        return None
    study = resolve_study(None, tasks)
    if study.demos is None:
        return None
    return dataclasses.replace(study, train={**study.train, "dataset": taskset.dataset})
