"""Tabletop task sets for the task-id mapping tests (``--tasks _shared_ids:...``).

Spawned eval workers inherit the test's ``sys.path``, so they resolve this module by name.
"""

from __future__ import annotations

import dataclasses

from capfloor.tasksets.tabletop import TabletopTaskSet, make_tabletop


def tabletop_shared_instruction() -> TabletopTaskSet:
    """Three goal-suite tasks where the third states the first's instruction, so it shares id 0 (as 16
    of LIBERO-90's tasks share an instruction): ids ``[0, 1, 0]``, two embedding rows (``n_task_ids``)."""
    taskset = make_tabletop(suites=["tabletop_goal"])
    first, second, third = taskset.tasks[:3]
    taskset.tasks = [first, second, dataclasses.replace(third, task_id=0, instruction=first.instruction)]
    return taskset


def tabletop_goal_two() -> TabletopTaskSet:
    """The first two goal-suite tasks (a checkpoint for this set has seen only them)."""
    taskset = make_tabletop(suites=["tabletop_goal"])
    taskset.tasks = taskset.tasks[:2]
    return taskset
