"""What ``capfloor tasks`` shows: every registered task set, its tasks, and whether it can run here."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.base import Task, TaskSet, task_list_change
from capfloor.tasksets.registry import get_taskset, taskset_names

__all__ = ["TaskSetInfo", "data_status", "describe", "catalog"]


@dataclass
class TaskSetInfo:
    """One row of the catalog.

    Attributes:
        name: registry name.
        simulator: whether the simulator can run here; ``simulator_note`` says why not or how.
        data: where the default demos are (``None`` when the task set names no default: record them
            with ``capfloor demos``); ``data_present`` whether they are on this machine and
            ``data_note`` what is there (:func:`data_status`).
        tasks: the ordered tasks, empty when they cannot be listed without the simulator.
        error: a one-line reason when the task set could not even be built.
    """

    name: str
    simulator: bool = False
    simulator_note: str = ""
    data: str | None = None
    data_present: bool = False
    data_note: str = ""
    tasks: list[Task] = field(default_factory=list)
    error: str | None = None


def describe(name: str) -> TaskSetInfo:
    """Build one :class:`TaskSetInfo`; never raises for a task set whose simulator is missing."""
    info = TaskSetInfo(name=name)
    try:
        ts = get_taskset(name)
        info.simulator, info.simulator_note = ts.available()
        info.tasks = list(ts.tasks)
        info.data = ts.dataset
        info.data_present, info.data_note = data_status(name, ts)
    except Exception as exc:  # noqa: BLE001 - a listing reports a broken task set, it does not stop
        info.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return info


def data_status(name: str, ts: TaskSet) -> tuple[bool, str]:
    """Whether task set ``name``'s default demos are on this machine, and a note on what is there.

    Present: the episodes, the task-set version capfloor recorded them for (and whether the task set
    has changed since), and where a repo id was found in the lerobot or Hugging Face cache. Absent:
    whether the default study records them on first use (:func:`capfloor.demos.default_demos_study`).
    """
    from capfloor.common.dataset_root import resolve_dataset_root
    from capfloor.demos.record import default_demos_study

    if ts.dataset is None:
        return False, ""
    first_use = default_demos_study(name, ts) is not None
    try:
        root = resolve_dataset_root(ts.dataset)
    except CapfloorError:
        return False, "absent: recorded on first use" if first_use else "absent"
    meta = root / "meta"
    parts = [f"{json.loads((meta / 'info.json').read_text()).get('total_episodes', '?')} episodes"]
    if (meta / "capfloor_demos.json").is_file():
        saved = json.loads((meta / "capfloor_demos.json").read_text())
        version = saved.get("taskset_version", 1)
        parts.append(f"task-set version {version}")
        names = [t.name for t in ts.tasks]
        why = task_list_change(list(saved.get("per_task", {})), names, version, ts.version)
        if why:
            parts.append(
                f"of an older task list ({why}){', recorded again on first use' if first_use else ''}"
            )
    if root != Path(ts.dataset).expanduser():
        parts.append(f"in {root}")
    return True, "present: " + ", ".join(parts)


def catalog(names: list[str] | None = None) -> list[TaskSetInfo]:
    """Describe ``names`` (default: every registered task set, in registration order)."""
    return [describe(n) for n in (names or taskset_names())]
