"""The LIBERO suite and task catalogue: which suites exist, their tasks, and their task ids.

The four standard suites, LIBERO-90 and LIBERO-PRO's perturbations of the standard suites
(:func:`taskset_names`); a suite's tasks as :class:`LiberoTask` read from the installed benchmark
(:func:`suite_tasks`); task ids numbered by distinct instruction (:func:`number_by_instruction`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.base import Task, normalize_instruction
from capfloor.tasksets.libero.sim import INSTALL_HINT, import_libero, suite_benchmark

__all__ = [
    "NOAA",
    "PRO_PERTURBATIONS",
    "STANDARD_SUITES",
    "SUITE_MAX_STEPS",
    "LiberoTask",
    "base_suite",
    "normalize_instruction",
    "number_by_instruction",
    "suite_tasks",
    "taskset_names",
]

STANDARD_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")
PRO_PERTURBATIONS = ("lan", "object", "swap", "task")

# Episode step limits per suite, from lerobot's src/lerobot/envs/libero.py (TASK_SUITE_MAX_STEPS:
# a margin over the longest training demo of each suite). openvla-oft's run_libero_eval.py uses the
# same values except 220 for libero_spatial; we follow lerobot. The no-op wait below is not counted.
SUITE_MAX_STEPS = {
    "libero_spatial": 280,
    "libero_object": 280,
    "libero_goal": 300,
    "libero_10": 520,
    "libero_90": 400,
}


def taskset_names() -> list[str]:
    """Every LIBERO task set :mod:`capfloor.tasksets.libero` registers, in order."""
    pro = [f"{suite}_{p}" for suite in STANDARD_SUITES for p in PRO_PERTURBATIONS]
    plain = ["libero", *STANDARD_SUITES, "libero_90"]
    return [*plain, *pro, *(f"{name}{NOAA}" for name in plain)]


# The suffix of a task set rendered without multisampling (``LiberoTaskSet(msaa=False)``).
NOAA = "_noaa"


def base_suite(benchmark: str) -> str:
    """``libero_object_lan`` -> ``libero_object``; a standard suite maps to itself."""
    for suite in (*STANDARD_SUITES, "libero_90"):
        if benchmark == suite or any(benchmark == f"{suite}_{p}" for p in PRO_PERTURBATIONS):
            return suite
    raise CapfloorError(f"unknown LIBERO suite {benchmark!r} (valid: {', '.join(taskset_names()[1:])})")


@dataclass(frozen=True)
class LiberoTask(Task):
    """A LIBERO task.

    Attributes:
        index: the task's index in its LIBERO suite (``suite.get_task(index)``, its bddl file and init
            states).
        prompt: the instruction the env states (``env.language_instruction``). On the ``_lan`` and
            ``_task`` suites this is LIBERO-PRO's perturbed instruction; elsewhere it equals
            :attr:`instruction`.
    """

    index: int = 0
    prompt: str = ""


@functools.cache
def suite_tasks(benchmark_name: str) -> tuple[LiberoTask, ...]:
    """The tasks of one LIBERO suite with suite-local ids (renumbered when suites are pooled)."""
    base_name = base_suite(benchmark_name)
    base = suite_benchmark(base_name)
    suite = suite_benchmark(benchmark_name)
    if suite.n_tasks != base.n_tasks:
        raise CapfloorError(
            f"LIBERO suite {benchmark_name!r} has {suite.n_tasks} tasks, its base {base_name!r} "
            f"{base.n_tasks} (reinstall the extra: {INSTALL_HINT})"
        )
    # Only the _lan and _task suites change the instruction; lerobot (and LIBERO-PRO's own scripts)
    # give the policy task.language elsewhere.
    reworded = benchmark_name in (f"{base_name}_lan", f"{base_name}_task")
    _, _, get_problem_info = import_libero()
    tasks = []
    for i in range(suite.n_tasks):
        task, base_task = suite.get_task(i), base.get_task(i)
        if task.name != base_task.name:
            raise CapfloorError(
                f"LIBERO suite {benchmark_name!r} task {i} is {task.name!r}, not its base {base_task.name!r}"
            )
        # The dataset's strings are LIBERO's filename-derived task.language; a reworded suite's
        # instruction lives only in its bddl file, which is what the env reads.
        prompt = (
            get_problem_info(suite.get_task_bddl_file_path(i))["language_instruction"] if reworded else ""
        )
        tasks.append(
            LiberoTask(
                task_id=i,
                suite=benchmark_name,
                name=task.name,
                instruction=base_task.language,
                max_steps=SUITE_MAX_STEPS[base_name],
                index=i,
                prompt=prompt or base_task.language,
            )
        )
    return tuple(tasks)


def number_by_instruction(tasks: list[LiberoTask]) -> list[LiberoTask]:
    """Give each task the index of its instruction among the distinct instructions, in task order."""
    ids: dict[str, int] = {}
    out = []
    for task in tasks:
        task_id = ids.setdefault(normalize_instruction(task.instruction), len(ids))
        out.append(LiberoTask(**{**task.__dict__, "task_id": task_id}))
    return out
