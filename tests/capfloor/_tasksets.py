"""Task-set factories the tests pass as ``--tasks _tasksets:NAME`` (``tests/capfloor`` is on sys.path)."""

from __future__ import annotations

from _tiny import TinyTaskSet

from capfloor.tasksets.tabletop import TabletopTaskSet, make_tabletop

# The shortest tabletop task (80 steps, one cube): the README's commands run on it in seconds.
TINY_TASK = "left_cube_to_plate"


def tiny_tabletop() -> TabletopTaskSet:
    """The tabletop task set cut to one task; its default demos stay ``data/tabletop``."""
    return make_tabletop(tasks=[TINY_TASK])


def tabletop_with_hub_demos() -> TabletopTaskSet:
    """Tabletop with demos that no cache holds (a repo id) and no study records."""
    ts = make_tabletop(tasks=[TINY_TASK])
    ts.dataset = "nobody/no-such-demos"
    return ts


def tiny_from_hub() -> TinyTaskSet:
    """The data-only tiny task set whose default demos are the hub dataset ``lerobot/libero``."""
    return TinyTaskSet(dataset="lerobot/libero")


# Two short tabletop tasks whose demos tests/capfloor/test_quantize.py records.
QUANTIZE_TASKS = ("left_cube_to_plate", "red_to_blue")


def two_tabletop_tasks() -> TabletopTaskSet:
    """Tabletop cut to :data:`QUANTIZE_TASKS` (the int8 calibration tests' task set)."""
    return make_tabletop(tasks=list(QUANTIZE_TASKS))
