"""What ``capfloor tasks`` shows: every registered task set, its tasks, and whether it can run here."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from capfloor.tasksets import get_taskset, taskset_names
from capfloor.tasksets.base import Task

__all__ = ["TaskSetInfo", "describe", "catalog"]


@dataclass
class TaskSetInfo:
    """One row of the catalog.

    Attributes:
        name: registry name.
        simulator: whether the simulator can run here; ``simulator_note`` says why not or how.
        data: where the default demos are and whether they are present (``None`` when the task set
            names no default: record them with ``capfloor demos``).
        tasks: the ordered tasks, empty when they cannot be listed without the simulator.
        error: a one-line reason when the task set could not even be built.
    """

    name: str
    simulator: bool = False
    simulator_note: str = ""
    data: str | None = None
    data_present: bool = False
    tasks: list[Task] = field(default_factory=list)
    error: str | None = None


def describe(name: str) -> TaskSetInfo:
    """Build one :class:`TaskSetInfo`; never raises for a task set whose simulator is missing."""
    info = TaskSetInfo(name=name)
    try:
        ts = get_taskset(name)
        info.simulator, info.simulator_note = ts.available()
        info.data = ts.dataset
        info.data_present = bool(ts.dataset) and Path(ts.dataset).expanduser().exists()
        info.tasks = list(ts.tasks)
    except Exception as exc:  # noqa: BLE001 - a listing reports a broken task set, it does not stop
        info.error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return info


def catalog(names: list[str] | None = None) -> list[TaskSetInfo]:
    """Describe ``names`` (default: every registered task set, in registration order)."""
    return [describe(n) for n in (names or taskset_names())]
