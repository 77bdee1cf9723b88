"""The floor report's per-task table: each task's success at each size of the floor's budget, and
the tasks in the order they fail as the size shrinks.

A task "fails from" the largest size at and below which it never again meets the target: scanning the
sizes from the smallest up, the last of the run whose seed-mean success on that task is under the
target. Tasks that fail from a larger size come first; a task that meets the target at the smallest
size fails from none, whatever a larger size scored (the LIBERO study's 0.54M, on 2 rollouts a task,
scored 0 of 2 on a task every smaller size met).
With a few rollouts per task and seed (the quick study's 100 rollouts spread over 20 tasks) each cell
is a coarse estimate: read the ordering, not single cells.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from capfloor.search.records import TrialRecord
from capfloor.search.report_plot import fmt_params

__all__ = ["seed_mean_per_task", "task_table", "task_table_markdown"]


def seed_mean_per_task(records: Sequence[TrialRecord]) -> dict[str, float]:
    """``{task: success}``, each task's success averaged over the seeds that rolled it out."""
    rates: dict[str, list[float]] = {}
    for r in records:
        for task, (k, n) in r.per_task.items():
            if n:
                rates.setdefault(task, []).append(k / n)
    return {task: float(np.mean(v)) for task, v in rates.items()}


def task_table(rows: Sequence[dict[str, Any]], target: float) -> dict[str, Any] | None:
    """``{"sizes": [params, ...] (ascending), "tasks": [{"task", "success": [rate or None per size],
    "fails_from": params or None}, ...]}`` over the candidate rows that hold per-task rates (None if
    none do: the oracle's, or a study recorded before per-task counts were kept)."""
    rows = sorted((r for r in rows if r.get("per_task")), key=lambda r: r["params"])
    if not rows:
        return None
    names = list(dict.fromkeys(t for r in rows for t in r["per_task"]))
    tasks = []
    for name in names:
        success = [r["per_task"].get(name) for r in rows]
        fails_from = None
        for r, rate in zip(rows, success, strict=True):
            if rate is None:
                continue  # not rolled out at this size
            if rate >= target:
                break
            fails_from = r["params"]
        tasks.append({"task": name, "success": success, "fails_from": fails_from})
    order = {name: i for i, name in enumerate(names)}
    tasks.sort(key=lambda t: (-(t["fails_from"] or 0), order[t["task"]]))
    return {"sizes": [r["params"] for r in rows], "tasks": tasks}


def task_table_markdown(table: dict[str, Any] | None, target: float) -> list[str]:
    """The table as markdown lines (none without per-task rates)."""
    if table is None:
        return []
    sizes = table["sizes"]
    lines = [
        f"Per-task success (%) at the floor's budget, seed means; tasks in the order they fall under "
        f"the target of {target:.0%} as the size shrinks:",
        "",
        "| task | " + " | ".join(fmt_params(p) for p in sizes) + " | fails from |",
        "|---" * (len(sizes) + 2) + "|",
    ]
    for t in table["tasks"]:
        cells = ["-" if x is None else f"{100 * x:.0f}" for x in t["success"]]
        fails = fmt_params(t["fails_from"]) if t["fails_from"] is not None else "none"
        lines.append(f"| {t['task']} | " + " | ".join(cells) + f" | {fails} |")
    return lines
