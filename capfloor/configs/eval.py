"""What an evaluation runs: the execution strategy and its knobs, and each task's embedding row.

:class:`EvalOptions` is the strategy with its knobs and the permutation probe, recorded in every
``eval.json``. :func:`policy_task_ids` maps a task set's tasks to a checkpoint's embedding rows by
instruction (so a pooled checkpoint runs on one of its suites, and LIBERO-90's tasks that share an
instruction share a row); :func:`permute_task_ids` rewrites that mapping for the probe.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

from capfloor.common.errors import CapfloorError

__all__ = ["PERMUTATIONS", "RUNTIMES", "EvalOptions", "policy_task_ids", "permute_task_ids"]

# The permutation probe's named mappings (an integer seed gives a random permutation within each suite):
# "rotate" gives every task the next task's id in its suite (the paper: 96.75% -> 6.5%), "first" gives
# every task its suite's first id (the paper's "task-0" probe: 16.2%).
PERMUTATIONS = ("rotate", "first")

# What rolls a checkpoint out: PyTorch, or its ONNX export on ONNX Runtime (``capfloor.deploy.onnx``),
# fp32 or int8-quantized on the checkpoint's demos (``capfloor.deploy.quantize``).
RUNTIMES = ("torch", "onnx", "onnx-int8")


@dataclass(frozen=True)
class EvalOptions:
    """How a checkpoint is rolled out; every field is recorded in the result's ``options``.

    Attributes:
        strategy: execution strategy (``minerva_models.EXECUTORS``).
        horizon: actions executed per chunk before replanning (chunking, bid, rtc; default 1).
        temperature: initial-noise scale of flow sampling (flow heads; default: the model's).
        ensemble_decay: temporal ensembling's ``coeff``: weights ``exp(-C * i)``, i = 0 the oldest
            chunk; positive C weights the oldest most (ACT, default 0.01), negative the newest.
        candidates: chunks sampled per replan by BID (default 16).
        permute_tasks: the permutation probe: ``"rotate"``, ``"first"`` or an integer seed (a random
            permutation of the ids within each suite); None evaluates the true mapping.
    """

    strategy: str = "temporal_ensembling"
    horizon: int | None = None
    temperature: float | None = None
    ensemble_decay: float | None = None
    candidates: int | None = None
    permute_tasks: str | None = None

    def __post_init__(self) -> None:
        from minerva_models import EXECUTORS

        if self.strategy not in EXECUTORS:
            raise CapfloorError(f"unknown strategy {self.strategy!r} (valid: {', '.join(EXECUTORS)})")
        if self.permute_tasks is not None:
            text = str(self.permute_tasks)
            if text not in PERMUTATIONS and not text.isdigit():
                raise CapfloorError(
                    f"permute_tasks={self.permute_tasks!r} must be rotate, first or a seed >= 0"
                )
            object.__setattr__(self, "permute_tasks", text)
        allowed = EXECUTORS.get(self.strategy).options
        for field_name, knob in self._KNOBS.items():
            if getattr(self, field_name) is not None and knob not in allowed:
                users = [s for s in EXECUTORS if knob in EXECUTORS.get(s).options]
                raise CapfloorError(
                    f"{field_name} does not apply to strategy {self.strategy!r} (it is a knob of "
                    f"{', '.join(users)})"
                )

    _KNOBS = {
        "horizon": "horizon",
        "temperature": "temperature",
        "ensemble_decay": "coeff",
        "candidates": "n_candidates",
    }

    def executor_kwargs(self) -> dict[str, Any]:
        """The knobs that are set, under ``make_executor``'s argument names."""
        return {knob: getattr(self, f) for f, knob in self._KNOBS.items() if getattr(self, f) is not None}

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items()}


def policy_task_ids(
    taskset, n_tasks: int, task_map: dict[int, str], tasks_present: Sequence[int] | None = None
) -> tuple[list[int | None], dict[str, str]]:
    """The checkpoint's embedding row for each task of ``taskset``, by instruction.

    Args:
        taskset: the task set evaluated.
        n_tasks: the checkpoint's embedding rows (``MinervaConfig.n_tasks``).
        task_map: the checkpoint's ``{task id: instruction}``; empty for a checkpoint saved without one,
            whose rows are then the tasks' own ``task_id``.
        tasks_present: the ids the checkpoint saw demos of (training's ``tasks_present``), if recorded.

    Returns:
        ``(ids, left_out)``: ``ids[i]`` is task ``i``'s row, or None for a task left out because the
        checkpoint had no demos of it; ``left_out`` names those tasks and says why.

    Raises:
        CapfloorError: a task whose instruction the checkpoint never saw, or ids outside its table.
    """
    from capfloor.tasksets.base import normalize_instruction

    by_text: dict[str, int] = {}
    for task_id, text in sorted(task_map.items()):
        by_text.setdefault(normalize_instruction(text), int(task_id))
    ids: list[int | None] = []
    unseen = []
    for task in taskset.tasks:
        row = by_text.get(normalize_instruction(task.instruction)) if by_text else task.task_id
        if row is None or not 0 <= row < n_tasks:
            unseen.append(task.name)
        ids.append(row)
    if unseen:
        shown = ", ".join(unseen[:3]) + (f" and {len(unseen) - 3} more" if len(unseen) > 3 else "")
        raise CapfloorError(
            f"the checkpoint never saw {len(unseen)} task(s) of {taskset.name!r}: {shown} "
            "(evaluate on the task set it was trained on, or one of its suites)"
        )
    left_out: dict[str, str] = {}
    if tasks_present is not None:
        present = {int(t) for t in tasks_present}
        for i, task in enumerate(taskset.tasks):
            if ids[i] not in present:
                left_out[task.name] = "no demos in the training dataset"
                ids[i] = None
    return ids, left_out


def permute_task_ids(ids: Sequence[int | None], suites: Sequence[str], mode: str) -> list[int | None]:
    """The permutation probe: rewrite the task -> embedding-row mapping within each suite.

    The distinct rows of a suite, in task order, are ``r_0 .. r_{m-1}``; ``"rotate"`` maps ``r_k`` to
    ``r_{k+1 mod m}``, ``"first"`` maps every row to ``r_0``, and an integer seed applies a random
    permutation of them (``numpy.random.default_rng(seed)``). Left-out tasks (None) stay None.
    """
    import numpy as np

    out = list(ids)
    for suite in dict.fromkeys(suites):
        rows = list(
            dict.fromkeys(r for r, s in zip(ids, suites, strict=True) if s == suite and r is not None)
        )
        if not rows:
            continue
        if mode == "rotate":
            new = rows[1:] + rows[:1]
        elif mode == "first":
            new = [rows[0]] * len(rows)
        elif str(mode).isdigit():
            new = [rows[k] for k in np.random.default_rng(int(mode)).permutation(len(rows))]
        else:
            raise CapfloorError(f"permute_tasks={mode!r} must be rotate, first or a seed >= 0")
        to = dict(zip(rows, new, strict=True))
        out = [to[r] if s == suite and r is not None else r for r, s in zip(out, suites, strict=True)]
    return out
