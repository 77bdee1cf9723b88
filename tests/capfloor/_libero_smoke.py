"""A two-task LIBERO-Object task set cut short, for the smoke run of ``studies/libero_cpu.yaml``
(``--set tasks=_libero_smoke:libero_object_two_short``). Spawned workers inherit the test's
``sys.path``, so they resolve this module too."""

from __future__ import annotations

import dataclasses

from capfloor.tasksets.libero import LiberoTaskSet, make_libero


def libero_object_two_short() -> LiberoTaskSet:
    """The first two LIBERO-Object tasks, each rollout cut to 30 control steps (a tenth of the
    suite's 280): the study's whole pipeline in minutes, success or not."""
    names = [t.name for t in make_libero("libero_object").tasks][:2]
    ts = make_libero("libero_object", tasks=names)
    ts._tasks = [dataclasses.replace(task, max_steps=30) for task in ts.tasks]  # a test-only task set
    return ts
