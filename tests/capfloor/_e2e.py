"""Two tabletop tasks for the end-to-end search test (``--tasks _e2e:two_goal_tasks``)."""

from __future__ import annotations

from capfloor.tasksets.tabletop import TabletopTaskSet


def two_goal_tasks() -> TabletopTaskSet:
    return TabletopTaskSet(suites=["tabletop_goal"], tasks=["red_to_blue", "green_to_yellow"])
