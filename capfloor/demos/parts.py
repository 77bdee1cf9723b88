"""Resumable, parallel demo recording: one finished LeRobot dataset per task, pooled at the end.

``capfloor demos libero`` renders for hours (about 17 s per kept demo on one core), so a cut-off
recording must not start over. Each task is recorded by :func:`capfloor.demos.record_demos` into its
own part, ``<out>.parts/<task_id>/``; a part with its ``meta/capfloor_demos.json`` and without the
``capfloor_demos.partial`` marker is finished and never recorded again. Rerunning the same command
keeps every finished part and records the rest (the task that was cut off restarts from its first
episode). When all parts are finished, lerobot's ``aggregate_datasets`` pools them, in task order, into
``<out>`` (the ``lerobot/libero`` schema of :mod:`capfloor.demos`, the instructions that
``capfloor train --tasks <set>`` maps to its task ids) and the parts are removed.

Workers: ``workers > 1`` records the unfinished tasks in that many parallel processes, dealt to them in
turn (task i to worker i mod workers; a LIBERO env pair per process, so memory grows with the
workers). A task's episodes do not depend on which process records it (its demo source is seeded by
its task id). The progress bar counts kept episodes over all workers and its ETA is the rate so far
times the episodes left.
"""

from __future__ import annotations

import contextlib
import io
import json
import multiprocessing as mp
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path

from capfloor.common.errors import CapfloorError
from capfloor.demos.record import (
    DEFAULT_VCODEC,
    DemoSummary,
    check_episodes_per_task,
    check_video_frames,
    demo_resolution,
    record_demos,
)

__all__ = ["parts_dir", "record_demos_in_parts"]

ETA_WINDOW_S = 24 * 3600.0
_SUMMARY = "capfloor_demos.json"
_PARTIAL = "capfloor_demos.partial"


class _OneTask:
    """A view of a task set with one task (what :func:`record_demos` records into one part)."""

    def __init__(self, taskset, task):
        self._taskset = taskset
        self.tasks = [task]

    def __getattr__(self, name):
        return getattr(self._taskset, name)


def parts_dir(out: str | Path) -> Path:
    """Where the per-task parts of ``out`` are recorded (beside it, so ``out`` stays a plain dataset)."""
    out = Path(out)
    return out.parent / f"{out.name}.parts"


def _finished(part: Path) -> bool:
    return (part / "meta" / _SUMMARY).is_file() and not (part / "meta" / _PARTIAL).exists()


def _part(parts: Path, task) -> Path:
    return parts / f"{task.task_id:04d}"


def _record_tasks(job: tuple) -> list[dict]:
    """Worker: record the parts of the tasks named in ``job``; returns their summaries."""
    taskset, names, parts, kwargs, queue = job
    by_name = {t.name: t for t in taskset.tasks}
    done = []
    for name in names:
        task = by_name[name]
        part = _part(Path(parts), task)
        if part.exists():
            shutil.rmtree(part)  # cut off while recording this task: it starts again
        summary = record_demos(
            _OneTask(taskset, task),
            part,
            progress=False,
            on_episode=(lambda: queue.put(1)) if queue is not None else None,
            **kwargs,
        )
        done.append(asdict(summary))
    return done


def record_demos_in_parts(
    taskset,
    out: str | Path,
    episodes_per_task: int,
    resolution: int | None,
    noise: float,
    workers: int = 1,
    overwrite: bool = False,
    vcodec: str = DEFAULT_VCODEC,
    progress: bool = True,
) -> DemoSummary:
    """Record ``taskset``'s demos into ``out`` part by part (see the module docstring); resumable.

    With ``workers > 1`` the task set is pickled into spawned worker processes.
    """
    out = Path(out)
    parts = parts_dir(out)
    if workers < 1:
        raise CapfloorError(f"--workers must be at least 1, got {workers}")
    check_episodes_per_task(episodes_per_task)
    resolution = demo_resolution(taskset, resolution)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise CapfloorError(
                f"{out} already exists and is not empty (pick another --out or pass --overwrite)"
            )
        shutil.rmtree(out)
    if overwrite and parts.exists():
        shutil.rmtree(parts)
    settings = {
        "taskset": taskset.name,
        "tasks": [t.name for t in taskset.tasks],
        "episodes_per_task": episodes_per_task,
        "resolution": resolution,
        "noise": noise,
        "vcodec": vcodec,
        "taskset_version": taskset.version,
    }
    stamp = parts / "settings.json"
    if parts.exists():
        recorded = json.loads(stamp.read_text()) if stamp.is_file() else None
        if recorded != settings:
            raise CapfloorError(
                f"{parts} holds a cut-off recording with other settings (rerun with the same options to "
                "resume it, or pass --overwrite to start again)"
            )
    parts.mkdir(parents=True, exist_ok=True)
    stamp.write_text(json.dumps(settings, indent=2))
    started = time.perf_counter()
    todo = [t.name for t in taskset.tasks if not _finished(_part(parts, t))]
    kept = episodes_per_task * (len(taskset.tasks) - len(todo))
    kwargs = {
        "episodes_per_task": episodes_per_task,
        "resolution": resolution,
        "noise": noise,
        "vcodec": vcodec,
    }
    total = episodes_per_task * len(taskset.tasks)
    _run(taskset, todo, parts, kwargs, workers, progress, kept, total)
    return _pool(taskset, parts, out, started)


def _run(taskset, todo, parts, kwargs, workers, progress, kept, total) -> None:
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

    from capfloor.common.progress import Progress

    columns = (
        TextColumn("[bold]demos[/] {task.fields[note]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    )
    n = max(1, min(workers, len(todo)))
    jobs = [todo[i::n] for i in range(n)]  # the tasks dealt to the workers in turn
    # rich's speed is over its last 30 s by default: with a kept demo every 15-60 s that window often
    # holds one sample and the ETA shows -:--:--; over the whole run it is the rate so far
    with Progress(*columns, disable=not progress, transient=False, speed_estimate_period=ETA_WINDOW_S) as bar:
        resumed = f"resumed, {kept} kept" if kept else ""
        job = bar.add_task("demos", total=total, completed=kept, note=resumed)
        if len(jobs) == 1:
            for names in jobs:

                class _Tick:
                    def put(self, _):
                        bar.update(job, advance=1)

                _record_tasks((taskset, names, str(parts), kwargs, _Tick()))
            return
        ctx = mp.get_context("spawn")  # MuJoCo and EGL state must not be forked
        with ctx.Manager() as manager:
            queue = manager.Queue()
            with ctx.Pool(len(jobs)) as pool:
                pending = pool.map_async(
                    _record_tasks, [(taskset, names, str(parts), kwargs, queue) for names in jobs]
                )
                while not pending.ready():
                    pending.wait(0.5)
                    while not queue.empty():
                        queue.get()
                        bar.update(job, advance=1)
                pending.get()  # re-raises a worker's error (a task the expert cannot do, ...)
                # leaving the block would terminate() the workers, and the resource tracker then
                # warns at exit of 2 leaked semaphores: let them exit on their own
                pool.close()
                pool.join()


def _pool(taskset, parts: Path, out: Path, started: float) -> DemoSummary:
    """Aggregate the finished parts, in task order, into ``out``; remove the parts."""
    import logging

    from lerobot.datasets.aggregate import aggregate_datasets

    roots = [_part(parts, t) for t in taskset.tasks]
    summaries = [json.loads((r / "meta" / _SUMMARY).read_text()) for r in roots]
    if out.exists():
        shutil.rmtree(out)  # an aggregation cut off before it finished
    level = logging.getLogger().level
    logging.getLogger().setLevel(logging.WARNING)
    # aggregate_datasets draws two tqdm bars of its own, seconds long, that a log shows as one line of
    # carriage returns each; tqdm takes sys.stderr when a bar is made (lerobot passes no ``disable``),
    # so the bars go to a buffer that is printed only if the pooling fails
    bars = io.StringIO()
    try:
        with contextlib.redirect_stderr(bars):
            aggregate_datasets(
                repo_ids=[f"capfloor/part-{r.name}" for r in roots],
                aggr_repo_id=f"capfloor/{taskset.name}",
                roots=roots,
                aggr_root=out,
            )
    except BaseException:
        sys.stderr.write(bars.getvalue())
        raise
    finally:
        logging.getLogger().setLevel(level)
    check_video_frames(out)
    summary = DemoSummary(
        root=str(out),
        taskset=taskset.name,
        episodes=sum(s["episodes"] for s in summaries),
        frames=sum(s["frames"] for s in summaries),
        attempts=sum(s["attempts"] for s in summaries),
        per_task={k: v for s in summaries for k, v in s["per_task"].items()},
        seconds=time.perf_counter() - started,
        taskset_version=taskset.version,
    )
    (out / "meta" / _SUMMARY).write_text(json.dumps(asdict(summary), indent=2))
    shutil.rmtree(parts)
    return summary
