"""A study's demos, recorded on first use: ``capfloor search``, ``train`` and ``sweep`` call
:func:`ensure_demos` before they read ``train.dataset``.

A task set whose episodes come from a demo source of its own (LIBERO: expert rollouts with the
cameras off, the successes rendered again) records in per-task parts (:mod:`capfloor.demos.parts`):
seconds per demo, so a recording cut off resumes from its finished tasks, and the study's
``demos.workers`` records that many tasks at once. Other task sets (tabletop: 400 demos in under a
minute) record in one process, and a cut-off recording starts again.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

from capfloor.common.errors import CapfloorError
from capfloor.demos.parts import parts_dir, record_demos_in_parts
from capfloor.demos.record import DEFAULT_EPISODES_PER_TASK, DEFAULT_NOISE, record_demos
from capfloor.tasksets.base import TaskSet, task_list_change

if TYPE_CHECKING:
    from capfloor.configs.study import StudyConfig

__all__ = ["ensure_demos"]


def ensure_demos(cfg: StudyConfig, taskset: TaskSet | None = None) -> None:
    """Record the study's demos (``cfg.demos``) when its ``train.dataset`` path does not hold a finished
    recording of the task set's current tasks yet.

    A recording cut off by Ctrl-C or a crash is resumed from its finished parts (a task set with a demo
    source), or recorded again from the start (``record_demos`` leaves its
    ``meta/capfloor_demos.partial`` marker there); so is one made for another task list (its
    ``meta/capfloor_demos.json`` names the tasks), as after an upgrade that changed the task set. A
    dataset capfloor did not record is left alone. ``taskset``: ``cfg.tasks`` already built, if the
    caller has it."""
    dataset = cfg.train.get("dataset")
    if cfg.demos is None or dataset is None:
        return
    from capfloor.tasksets.registry import get_taskset

    path = Path(dataset)
    taskset = taskset if taskset is not None else get_taskset(cfg.tasks)
    in_parts = taskset.make_demo_source is not None
    if in_parts and parts_dir(path).exists():
        if path.exists():  # only the pooling of finished parts writes here: it was cut off
            shutil.rmtree(path)
        _record(taskset, cfg.demos, path, in_parts, overwrite=False)
        return
    if path.exists() and not (path / "meta" / "capfloor_demos.partial").exists():
        summary = path / "meta" / "capfloor_demos.json"
        if not summary.exists():
            return
        saved = json.loads(summary.read_text())
        recorded = list(saved.get("per_task", {}))
        names = [t.name for t in taskset.tasks]
        why = task_list_change(recorded, names, saved.get("taskset_version", 1), taskset.version)
        if not why:
            return
        print(f"{dataset} holds demos of an older {taskset.name} task list ({why}): recording them again")
    _record(taskset, cfg.demos, path, in_parts, overwrite=path.exists())


def _record(taskset: TaskSet, demos: dict, path: Path, in_parts: bool, overwrite: bool) -> None:
    args = dict(demos)
    if in_parts:
        known = {"episodes_per_task", "resolution", "noise", "workers", "vcodec", "progress"}
        unknown = sorted(set(args) - known)
        if unknown:
            raise CapfloorError(
                f"study demos section: unknown key {unknown[0]!r} (use {', '.join(sorted(known))})"
            )
        args.setdefault("episodes_per_task", DEFAULT_EPISODES_PER_TASK)
        args.setdefault("resolution", None)
        args.setdefault("noise", DEFAULT_NOISE)
        record_demos_in_parts(taskset, path, overwrite=overwrite, **args)
        return
    if "workers" in args:
        raise CapfloorError(
            f"study demos section: workers applies to task sets that record in parts (LIBERO), not "
            f"{taskset.name!r} (drop it)"
        )
    try:
        record_demos(taskset, path, overwrite=overwrite, **args)
    except TypeError as exc:
        raise CapfloorError(f"study demos section: {exc} (use record_demos arguments)") from exc
