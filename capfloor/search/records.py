"""What the planner knows of a trial, and what it proposes: records, proposals, roles, trainings used.

A :class:`TrialRecord` is one Optuna trial as the decision reads it (``capfloor.search.storage``
writes them); a :class:`Proposal` is the next trial the planner asks for. Pure data, no I/O.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

__all__ = [
    "COUNTED",
    "EXTEND_ROLES",
    "PHASE2_ROLES",
    "Proposal",
    "TrialRecord",
    "knob_key",
    "same_budget",
    "same_trial_checkpoint",
    "trainings_used",
]


@dataclass
class TrialRecord:
    """What the planner and the report need from one Optuna trial."""

    number: int
    state: str
    key: str | None
    knobs: dict[str, float]
    seed: int
    role: str
    params: int | None = None
    vision_params: int | None = None
    head_params: int | None = None
    successes: int = 0
    rollouts: int = 0
    success: float | None = None
    low: float | None = None
    high: float | None = None
    per_suite: dict[str, list[int]] = field(default_factory=dict)
    per_task: dict[str, list[int]] = field(default_factory=dict)
    verdict: str | None = None
    rule: str | None = None
    worker: str | None = None
    budget: float = 1.0
    steps: int | None = None


# Roles of the multi-knob phase (``capfloor.search.multiknob``): its candidates leave the uniform-scaling
# axis, so they never enter the bracket decided here.
PHASE2_ROLES = ("multiknob-probe", "multiknob", "multiknob-confirm", "multiknob-extend")

# Roles of trials that evaluate a finished training further instead of training (see ``next_evidence``).
EXTEND_ROLES = ("extend", "multiknob-extend")


def knob_key(knobs: dict[str, float]) -> tuple[tuple[str, float], ...]:
    return tuple(sorted((k, round(float(v), 6)) for k, v in knobs.items()))


def same_budget(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-6 * max(a, b)


@dataclass(frozen=True)
class Proposal:
    """The next trial to run: fixed knobs, training seed index, why, and its training budget."""

    knobs: dict[str, float]
    seed: int
    role: str
    budget: float = 1.0
    key: str | None = None  # ``extend``: the trial whose training is evaluated further


# Trial states that have used (or hold) a training.
COUNTED = ("complete", "running", "waiting", "fail", "pruned")


def trainings_used(records: Sequence[TrialRecord]) -> int:
    keys = set()
    for r in records:
        if r.state in COUNTED:
            keys.add(r.key if r.key is not None else f"#{r.number}")
    return len(keys)


def same_trial_checkpoint(recorded: object, checkpoint: object) -> bool:
    """Whether a path recorded in a floor measurement names ``checkpoint``: compared by the trial's
    own tail (``trials/KEY/train/checkpoint``), since the run folder may have been moved or renamed."""
    from pathlib import Path

    return Path(str(recorded or "")).parts[-4:] == Path(str(checkpoint)).parts[-4:]
