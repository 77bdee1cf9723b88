"""Where the floor is decided: pure functions of the finished trials, no I/O.

:func:`decide_floor` turns trial records into the bracket (the largest failing candidate ``lo``, the
smallest passing one above it ``hi``); :func:`plan` says what to run next: anchors along the width
axis first, then bisection of the bracket, then confirmation seeds once the bracket is within
``resolution``. A pass below a larger failing size is a lucky evaluation and is ignored.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from capfloor.search.statistics import wilson_interval
from capfloor.study import StudyConfig

__all__ = [
    "FloorState",
    "Group",
    "Proposal",
    "TrialRecord",
    "PHASE2_ROLES",
    "decide_floor",
    "knob_key",
    "phase2_groups",
    "plan",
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
    verdict: str | None = None
    rule: str | None = None
    worker: str | None = None


# Roles of the multi-knob phase (``capfloor.search.multiknob``): its candidates leave the uniform-scaling
# axis, so they never enter the bracket decided here.
PHASE2_ROLES = ("multiknob-probe", "multiknob", "multiknob-confirm")


def knob_key(knobs: dict[str, float]) -> tuple[tuple[str, float], ...]:
    return tuple(sorted((k, round(float(v), 6)) for k, v in knobs.items()))


@dataclass
class Group:
    """All finished trainings of one candidate (same knobs, different seeds)."""

    knobs: dict[str, float]
    params: int
    records: list[TrialRecord]
    status: str
    confirmed: bool

    @property
    def width(self) -> float:
        return self.knobs["width"]

    @property
    def seeds(self) -> list[int]:
        return sorted({r.seed for r in self.records})


@dataclass
class FloorState:
    """The decision so far: the bracket ``(lo, hi)`` and whether ``hi`` is the confirmed floor."""

    groups: list[Group]
    lo: Group | None
    hi: Group | None
    closed: bool
    done: bool
    reason: str

    @property
    def floor(self) -> Group | None:
        """The floor; when the search stopped early, the best candidate so far (a confirmed pass if any)."""
        if self.hi is None or self.hi.confirmed:
            return self.hi
        lo_params = self.lo.params if self.lo is not None else 0
        confirmed = [g for g in self.groups if g.confirmed and g.status == "pass" and g.params > lo_params]
        return min(confirmed, key=lambda g: g.params) if confirmed else self.hi

    def ratio(self) -> float | None:
        if self.lo is None or self.hi is None:
            return None
        return self.hi.params / self.lo.params


@dataclass(frozen=True)
class Proposal:
    """The next trial to run: fixed knobs, training seed index, and why."""

    knobs: dict[str, float]
    seed: int
    role: str


def _group(records: Sequence[TrialRecord], cfg: StudyConfig, phase2: bool = False) -> list[Group]:
    by: dict[tuple, list[TrialRecord]] = {}
    for r in records:
        if (r.role in PHASE2_ROLES) != phase2:
            continue
        if r.state == "complete" and r.success is not None and r.params is not None:
            by.setdefault(knob_key(r.knobs), []).append(r)
    groups = []
    d = cfg.decision
    for recs in by.values():
        seen: dict[int, TrialRecord] = {}
        for r in sorted(recs, key=lambda r: r.number):
            seen.setdefault(r.seed, r)
        recs = sorted(seen.values(), key=lambda r: r.seed)
        confirmed = len(recs) >= d.seeds and d.seeds > 1
        if confirmed:
            pooled = sum(r.successes for r in recs) / max(1, sum(r.rollouts for r in recs))
            status = "pass" if pooled >= cfg.target - d.confirm_margin else "fail"
        else:
            status = recs[0].verdict or "fail"
        groups.append(Group(dict(recs[0].knobs), int(recs[0].params), recs, status, confirmed))
    return sorted(groups, key=lambda g: g.params)


def phase2_groups(records: Sequence[TrialRecord], cfg: StudyConfig) -> list[Group]:
    """The multi-knob phase's candidates, grouped like the bracket's (a confirmed group's status pooled)."""
    return _group(records, cfg, phase2=True)


def decide_floor(records: Sequence[TrialRecord], cfg: StudyConfig) -> FloorState:
    """The bracket from finished trials: ``lo`` the largest failing size, ``hi`` the smallest pass above it.

    A pass below a larger failing size is treated as a lucky evaluation and ignored. ``closed`` when
    ``hi / lo <= resolution`` (or ``hi`` is the smallest width of the space); ``done`` when ``hi`` is
    also confirmed by all its seeds, or when nothing in the space passes.
    """
    groups = _group(records, cfg)
    d = cfg.decision
    low_w, high_w = cfg.space.width
    fails = [g for g in groups if g.status == "fail"]
    lo = max(fails, key=lambda g: g.params) if fails else None
    above = [g for g in groups if g.status == "pass" and (lo is None or g.params > lo.params)]
    hi = min(above, key=lambda g: g.params) if above else None
    closed = False
    if hi is not None:
        at_bottom = hi.width <= low_w * (1 + 1e-9)
        closed = at_bottom or (lo is not None and hi.params / lo.params <= d.resolution)
    full = hi is not None and (hi.confirmed or d.seeds <= 1)
    if closed and full and not _needs_confirmation(lo, cfg):
        return FloorState(
            groups, lo, hi, True, True, "floor" if lo is not None else "floor at the smallest width"
        )
    if hi is None and lo is not None and lo.width >= high_w * (1 - 1e-9):
        return FloorState(groups, lo, hi, False, True, "no candidate in the space meets the target")
    return FloorState(groups, lo, hi, closed, False, "searching")


def _needs_confirmation(group: Group | None, cfg: StudyConfig) -> bool:
    """A single-seed failure inside the indifference zone: one training seed can move it across the target."""
    if group is None or group.confirmed or cfg.decision.seeds <= 1:
        return False
    k = sum(r.successes for r in group.records)
    n = sum(r.rollouts for r in group.records)
    return group.status == "fail" and wilson_interval(k, n, 0.95)[1] >= cfg.target - cfg.decision.indifference


def trainings_used(records: Sequence[TrialRecord]) -> int:
    keys = set()
    for r in records:
        if r.state in ("complete", "running", "waiting", "fail", "pruned"):
            keys.add(r.key if r.key is not None else f"#{r.number}")
    return len(keys)


def plan(
    records: Sequence[TrialRecord], cfg: StudyConfig, params_of: Callable[[float], int]
) -> tuple[str, Proposal | None, FloorState]:
    """Next step: ``("run", proposal)``, ``("wait", None)`` (running trials decide) or ``("done", None)``."""
    state = decide_floor(records, cfg)
    active = [r for r in records if r.state in ("running", "waiting")]
    if state.done:
        return "done", None, state
    if trainings_used(records) >= cfg.decision.max_trainings:
        state.reason = "trial budget spent"
        return ("wait" if active else "done"), None, state
    low_w, high_w = cfg.space.width
    tried = {(knob_key({"width": r.knobs["width"]}), r.seed) for r in records if "width" in r.knobs}
    busy_widths = sorted(r.knobs["width"] for r in active if "width" in r.knobs)

    def fresh(width: float, seed: int = 0) -> bool:
        return (knob_key({"width": width}), seed) not in tried

    for a in cfg.space.first_anchors():
        if fresh(a):
            return "run", Proposal({"width": a}, 0, "anchor"), state
    lo, hi = state.lo, state.hi
    if state.closed:
        # Confirm a borderline failure below the floor first: if it passes, it is the new floor.
        for group in ([lo] if _needs_confirmation(lo, cfg) else []) + [hi]:
            done_or_busy = {r.seed for r in records if knob_key(r.knobs) == knob_key(group.knobs)}
            missing = [s for s in range(cfg.decision.seeds) if s not in done_or_busy]
            if missing:
                return "run", Proposal(dict(group.knobs), missing[0], "confirm"), state
            if len(done_or_busy) < cfg.decision.seeds or not group.confirmed:
                return ("wait" if active else "done"), None, state
        return ("wait" if active else "done"), None, state
    left = lo.width if lo is not None else low_w
    right = hi.width if hi is not None else high_w
    left_p = lo.params if lo is not None else params_of(low_w)
    right_p = hi.params if hi is not None else params_of(high_w)
    # An untested end of the space is probed once the bracket to it is narrow.
    if lo is None and right_p / left_p <= cfg.decision.resolution and fresh(low_w):
        if not any(abs(w - low_w) < 1e-9 for w in busy_widths):
            return "run", Proposal({"width": low_w}, 0, "search"), state
    if hi is None and right_p / left_p <= cfg.decision.resolution and fresh(high_w):
        if not any(abs(w - high_w) < 1e-9 for w in busy_widths):
            return "run", Proposal({"width": high_w}, 0, "search"), state
    # Split the widest gap left by the running trials inside the bracket (plain bisection with one worker).
    cuts = [left] + [w for w in busy_widths if left < w < right] + [right]
    best = None
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        ratio = params_of(b) / max(params_of(a), 1)
        if ratio > cfg.decision.resolution and (best is None or ratio > best[0]):
            best = (ratio, a, b)
    if best is not None:
        mid = math.sqrt(best[1] * best[2])
        if fresh(mid):
            return "run", Proposal({"width": mid}, 0, "search"), state
    return ("wait" if active else "done"), None, state
