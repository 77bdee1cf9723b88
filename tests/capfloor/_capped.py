"""Tabletop task sets that let an eval worker keep one env alive (``--tasks _capped:...``)."""

from __future__ import annotations

from capfloor.tasksets.tabletop import TabletopTaskSet, make_tabletop


def tabletop_one_live_env() -> TabletopTaskSet:
    taskset = make_tabletop(suites=["tabletop_goal"])
    taskset.max_live_envs = 1
    return taskset
