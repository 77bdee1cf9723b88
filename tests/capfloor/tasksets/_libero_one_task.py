"""A one-task LIBERO task set for CLI round trips (``--tasks _libero_one_task:libero_object_first``).

``capfloor eval`` evaluates every task of a task set; one task keeps a real rollout under a minute.
Spawned eval workers inherit the test's ``sys.path``, so they resolve this module too.
"""

from __future__ import annotations

from capfloor.tasksets.libero import LiberoTaskSet, make_libero


def libero_object_first() -> LiberoTaskSet:
    names = [t.name for t in make_libero("libero_object").tasks]
    return make_libero("libero_object", tasks=names[:1])


def libero_object_first_short() -> LiberoTaskSet:
    """The same task cut to 40 control steps: an untrained policy's rollout ends at the limit in a
    tenth of the suite's 280 (each LIBERO step renders two views)."""
    import dataclasses

    ts = libero_object_first()
    ts._tasks = [dataclasses.replace(task, max_steps=40) for task in ts.tasks]  # a test-only task set
    return ts
