"""A two-task LIBERO-Object task set whose rollouts are cut short, for the smoke run of
``studies/libero_cpu.yaml`` (``--set tasks=_libero_smoke:libero_object_two_short``). Spawned workers
inherit the test's ``sys.path``, so they resolve this module too."""

from __future__ import annotations

import dataclasses
import functools

from capfloor.tasksets.libero import LiberoTaskSet, make_libero


def _full_length_demos(full: LiberoTaskSet, task, **kwargs):
    """The demo source of ``task`` at its full length: the expert needs more than the cut rollouts."""
    return full.make_demo_source(next(t for t in full.tasks if t.name == task.name), **kwargs)


def libero_object_two_short() -> LiberoTaskSet:
    """The first two LIBERO-Object tasks as the study renders them (no MSAA), each policy rollout
    cut to 30 control steps (a tenth of the suite's 280): the study's whole pipeline in minutes,
    success or not. Demos are recorded at full length."""
    names = [t.name for t in make_libero("libero_object_noaa").tasks][:2]
    full = make_libero("libero_object_noaa", tasks=names)
    ts = make_libero("libero_object_noaa", tasks=names)
    ts._tasks = [dataclasses.replace(task, max_steps=30) for task in full.tasks]  # a test-only task set
    ts.make_demo_source = functools.partial(_full_length_demos, full)
    return ts
