"""What an evaluation produced: each rollout (:class:`Episode`), and :class:`EvalResult` with its
per-task, per-suite and overall summaries (Wilson 95% intervals) and its ``eval.json`` form.

Results of one evaluator merge (:meth:`EvalResult.merge`), so a sequential test can add batches of
rollouts; :meth:`EvalResult.save` / :meth:`EvalResult.from_json` write and read the JSON file.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.common.stats import wilson_interval

__all__ = ["Episode", "EvalResult"]


@dataclass(frozen=True)
class Episode:
    """One rollout: which task and init state, whether it succeeded, and how many steps it ran.

    ``task_id`` is the task's index in the task set's ``tasks`` (what :meth:`Evaluator.run` takes); it is
    the policy's embedding row too, except where tasks share an instruction (``libero_90``) or the
    checkpoint was trained on another task set (see :func:`policy_task_ids`).
    """

    task_id: int
    suite: str
    init_index: int
    success: bool
    length: int


def _summary(k: int, n: int, lengths: list[int]) -> dict[str, Any]:
    lo, hi = wilson_interval(k, n)
    return {
        "successes": k,
        "n": n,
        "success": k / n if n else 0.0,
        "ci95": [lo, hi],
        "mean_length": sum(lengths) / len(lengths) if lengths else 0.0,
    }


@dataclass
class EvalResult:
    """Rollout outcomes and their summaries.

    Attributes:
        taskset: task set name.
        checkpoint: the evaluated checkpoint (or ``"expert"``).
        strategy: execution strategy.
        episodes: every rollout, sorted by (task_id, init_index).
        task_names: ``{task_id: name}`` of the evaluated tasks.
        wall_s: wall-clock seconds the rollouts took (summed over merged results).
        options: the :class:`EvalOptions` the rollouts ran with (``EvalOptions.to_dict``).
        left_out: ``{task name: why}`` of the task set's tasks that were not evaluated (no demos).
    """

    taskset: str
    checkpoint: str
    strategy: str
    episodes: list[Episode] = field(default_factory=list)
    task_names: dict[int, str] = field(default_factory=dict)
    wall_s: float = 0.0
    options: dict[str, Any] = field(default_factory=dict)
    left_out: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.episodes = sorted(self.episodes, key=lambda e: (e.task_id, e.init_index))

    @property
    def n_rollouts(self) -> int:
        return len(self.episodes)

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    def per_task(self) -> dict[int, dict[str, Any]]:
        """``{task_id: {suite, name, successes, n, success, ci95, mean_length}}``."""
        out: dict[int, dict[str, Any]] = {}
        for task_id in sorted({e.task_id for e in self.episodes}):
            eps = [e for e in self.episodes if e.task_id == task_id]
            out[task_id] = {
                "suite": eps[0].suite,
                "name": self.task_names.get(task_id, str(task_id)),
                **_summary(sum(e.success for e in eps), len(eps), [e.length for e in eps]),
            }
        return out

    def per_suite(self) -> dict[str, dict[str, Any]]:
        """``{suite: {successes, n, success, ci95, mean_length, tasks}}`` (suites in task-id order)."""
        out: dict[str, dict[str, Any]] = {}
        for suite in dict.fromkeys(e.suite for e in self.episodes):
            eps = [e for e in self.episodes if e.suite == suite]
            out[suite] = {
                **_summary(sum(e.success for e in eps), len(eps), [e.length for e in eps]),
                "tasks": len({e.task_id for e in eps}),
            }
        return out

    @property
    def overall(self) -> float:
        """Mean of the suites' success rates (the paper's headline number)."""
        suites = self.per_suite()
        return sum(s["success"] for s in suites.values()) / len(suites) if suites else 0.0

    @property
    def interval(self) -> tuple[float, float]:
        """Wilson 95% interval of the pooled success rate (equals :attr:`overall` for equal suite sizes)."""
        return wilson_interval(self.successes, self.n_rollouts)

    def merge(self, other: EvalResult) -> EvalResult:
        """Both results' rollouts together; the same (task, init state) twice is an error."""
        if (other.taskset, other.checkpoint, other.strategy, other.options) != (
            self.taskset,
            self.checkpoint,
            self.strategy,
            self.options,
        ):
            raise CapfloorError(
                "cannot merge evaluations of different checkpoints, task sets or strategies "
                "(merge results of one Evaluator)"
            )
        seen = {(e.task_id, e.init_index) for e in self.episodes}
        dup = [(e.task_id, e.init_index) for e in other.episodes if (e.task_id, e.init_index) in seen]
        if dup:
            raise CapfloorError(
                f"both results contain rollout (task, init) {dup[0]} (evaluate disjoint init ranges)"
            )
        return EvalResult(
            self.taskset,
            self.checkpoint,
            self.strategy,
            self.episodes + other.episodes,
            {**self.task_names, **other.task_names},
            self.wall_s + other.wall_s,
            dict(self.options),
            {**self.left_out, **other.left_out},
        )

    def to_json(self) -> dict[str, Any]:
        lo, hi = self.interval
        return {
            "taskset": self.taskset,
            "checkpoint": self.checkpoint,
            "strategy": self.strategy,
            "options": self.options,
            "left_out": self.left_out,
            "overall": self.overall,
            "ci95": [lo, hi],
            "n_rollouts": self.n_rollouts,
            "successes": self.successes,
            "wall_s": self.wall_s,
            "per_suite": self.per_suite(),
            "per_task": {str(k): v for k, v in self.per_task().items()},
            "task_names": {str(k): v for k, v in self.task_names.items()},
            "episodes": [asdict(e) for e in self.episodes],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any] | str | Path) -> EvalResult:
        if isinstance(data, (str, Path)):
            data = json.loads(Path(data).read_text())
        return cls(
            taskset=data["taskset"],
            checkpoint=data["checkpoint"],
            strategy=data["strategy"],
            episodes=[Episode(**e) for e in data["episodes"]],
            task_names={int(k): v for k, v in data.get("task_names", {}).items()},
            wall_s=float(data.get("wall_s", 0.0)),
            options=dict(data.get("options") or {}),
            left_out=dict(data.get("left_out") or {}),
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        return path
