"""Where the floor is decided: pure functions of the finished trials, no I/O.

:func:`decide_floor` turns trial records into the bracket (the largest failing candidate ``lo``, the
smallest passing one above it ``hi``); :func:`plan` says what to run next: anchors along the width
axis first, then bisection of the bracket, then confirmation seeds once the bracket is within
``resolution``. A pass below a larger failing size is a lucky evaluation and is ignored.

The budget check: once the bracket closes at budget ``B`` (the study's training steps), the largest
failing candidate below the floor (with no floor, the largest candidate of the space) is retrained
at ``budget_check x B`` under the same seeds protocol.
If it passes there, by more than the indifference zone's width above its result at ``B``, the
floor is ``budget_bound`` (and with ``budget_doublings`` left, the bracket is
searched again at the larger budget, whose floor is checked the same way); if it still fails it is
``capacity_bound``; with the check off or impossible (nothing below the floor) it is ``unchecked``.
Groups and the bracket are per budget: a pass at ``2B`` does not move the floor at ``B``.

The trial budget: ``decision.max_trainings`` is every training of the study, all phases and budgets
together (a ``teacher: auto`` teacher aside), and no training starts past it. They are drawn in the
order the phases run: the bracket (at every budget searched) first, leaving what its budget check may
still need (:func:`check_need`, at most ``decision.check_reserve``); then the check; then the
multi-knob phase (``capfloor.search.multiknob``) gets what is left. See :func:`within_budget`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from capfloor.configs.study import StudyConfig
from capfloor.search.records import (
    COUNTED,
    EXTEND_ROLES,
    Proposal,
    TrialRecord,
    knob_key,
    same_budget,
    trainings_used,
)
from capfloor.search.seeds import Group, groups_of, next_evidence

__all__ = [
    "FloorState",
    "budget_gain_p",
    "check_need",
    "decide_bracket",
    "decide_floor",
    "plan",
    "real_gain",
    "within_budget",
]


@dataclass
class FloorState:
    """The decision so far: the bracket ``(lo, hi)`` and whether ``hi`` is the confirmed floor.

    ``groups``, ``lo`` and ``hi`` are those of ``budget``, the largest budget searched (1: the
    study's steps). ``kind`` is the floor's kind (``capacity_bound``, ``budget_bound``,
    ``unchecked``); ``check`` the budget check's group (``lo`` retrained at ``check_budget``), if run;
    ``levels`` the state at each budget searched, smallest first (this state is the last).
    """

    groups: list[Group]
    lo: Group | None
    hi: Group | None
    closed: bool
    done: bool
    reason: str
    budget: float = 1.0
    kind: str = "unchecked"
    check: Group | None = None
    check_budget: float | None = None
    levels: list[FloorState] = field(default_factory=list, repr=False)  # includes this state
    all_groups: list[Group] = field(default_factory=list, repr=False)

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


def decide_floor(records: Sequence[TrialRecord], cfg: StudyConfig) -> FloorState:
    """The floor and its kind: the bracket at each budget searched, and the budget check of the last.

    See :func:`decide_bracket` for one budget. The check of a closed bracket is decided like any
    candidate under the seeds protocol: a pass needs all ``seeds`` (pooled); a failure is final unless
    it is a single seed inside the indifference zone. A pass makes the floor budget-bound only with a
    :func:`real_gain` over the failure (looked at after every check training, then once more on full
    evaluations of all seeds at both budgets). The state is ``done`` once the last bracket is done and
    its check decided (or not possible).
    """
    d = cfg.decision
    # One Group object per (candidate, budget), shared by every level, the check and ``all_groups``.
    by_budget: dict[float, list[Group]] = {}
    for g in groups_of(records, cfg, None):
        by_budget.setdefault(round(g.budget, 6), []).append(g)
    all_groups = sorted((g for gs in by_budget.values() for g in gs), key=lambda g: (g.params, g.budget))

    def at(budget: float) -> list[Group]:
        return by_budget.get(round(budget, 6), [])

    levels: list[FloorState] = []
    budget = 1.0
    while True:
        state = decide_bracket(records, cfg, budget, at(budget))
        levels.append(state)
        state.levels = levels
        state.all_groups = all_groups
        # With no floor (nothing in the space passes), the largest candidate is the one checked: is
        # the target out of the space's reach, or only of the budget's?
        if not state.done or d.budget_check == 0 or state.lo is None:
            return state
        state.check_budget = budget * d.budget_check
        state.check = _find(at(state.check_budget), state.lo.knobs)
        verdict = _check_verdict(state.check, cfg)
        if state.check is not None:
            if not real_gain(state.lo, state.check, cfg, full=False):
                verdict = "fail"  # pass or fail, no further above the failure than noise takes it
            elif verdict == "pass" and not (state.lo.confirmed or d.seeds <= 1):
                verdict = None  # compare on equal terms: the failure's seeds too, each evaluated in full
            elif verdict == "pass" and not real_gain(state.lo, state.check, cfg):
                verdict = "fail"
        if verdict is None:
            state.done, state.reason = False, "budget check"
            return state
        if verdict == "fail":
            state.kind = "capacity_bound"
            return state
        state.kind = "budget_bound"
        if len(levels) > d.budget_doublings:
            return state
        budget = state.check_budget


def _find(groups: Sequence[Group], knobs: dict[str, float]) -> Group | None:
    return next((g for g in groups if knob_key(g.knobs) == knob_key(knobs)), None)


def _check_verdict(group: Group | None, cfg: StudyConfig) -> str | None:
    """``pass``/``fail`` once the checked candidate is decided on its seeds (at most ``seeds``), else None."""
    if group is None or not group.decided:
        return None
    if group.status == "pass":
        return "pass" if group.confirmed else None
    return "fail"


def real_gain(before: Group, after: Group, cfg: StudyConfig, full: bool = True) -> bool:
    """Whether ``after`` (the larger budget) beats ``before`` by more than the width of the
    indifference zone (``2 x indifference``), and significantly (one-sided Fisher exact test at
    ``decision.alpha``).

    The checked candidate was picked for failing just below the target: inside the zone it passes or
    fails on noise alone (seeds, rollouts, the sequential test's early stops), and that pass would call
    a capacity floor budget-bound; a move across the whole zone is what the study cares about. With
    ``full``, only trainings that ran the whole evaluation count when there are any (early stops,
    SPRT or hopeless, are biased); without, every rollout so far (the quick look after each check).
    """
    k0, n0 = _full_counts(before) if full else _all_counts(before)
    k1, n1 = _full_counts(after) if full else _all_counts(after)
    if n0 == 0 or n1 == 0:
        return False
    gain = k1 / n1 - k0 / n0
    return gain > 2 * cfg.decision.indifference and budget_gain_p(k0, n0, k1, n1) < cfg.decision.alpha


def _all_counts(group: Group) -> tuple[int, int]:
    return sum(r.successes for r in group.records), sum(r.rollouts for r in group.records)


def _full_counts(group: Group) -> tuple[int, int]:
    full = [r for r in group.records if r.rule == "budget"] or group.records  # the whole eval budget ran
    return sum(r.successes for r in full), sum(r.rollouts for r in full)


def budget_gain_p(k0: int, n0: int, k1: int, n1: int) -> float:
    """One-sided p-value that ``k1 / n1`` is a higher success rate than ``k0 / n0``."""
    from scipy.stats import fisher_exact

    return float(fisher_exact([[k1, n1 - k1], [k0, n0 - k0]], alternative="greater").pvalue)


def decide_bracket(
    records: Sequence[TrialRecord], cfg: StudyConfig, budget: float = 1.0, groups: list[Group] | None = None
) -> FloorState:
    """The bracket at one budget: ``lo`` the largest failing size, ``hi`` the smallest pass above it.

    Sizes count by their seed-level status (decided, or leaning while undecided). A pass below a
    larger failing size is treated as a lucky evaluation and ignored. ``closed`` when ``hi / lo <=
    resolution`` (or ``hi`` is the smallest width of the space); ``done`` when ``hi`` is also decided
    a pass on at least ``seeds`` seeds and ``lo`` decided a failure, or when the largest size of the
    space is decided a failure.
    """
    groups = groups_of(records, cfg, budget) if groups is None else groups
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
    full = hi is not None and hi.confirmed
    if closed and full and (lo is None or lo.decided):
        reason = "floor" if lo is not None else "floor at the smallest width"
        return FloorState(groups, lo, hi, True, True, reason, budget)
    if hi is None and lo is not None and lo.decided and lo.width >= high_w * (1 - 1e-9):
        return FloorState(groups, lo, hi, False, True, "no candidate in the space meets the target", budget)
    return FloorState(groups, lo, hi, closed, False, "searching", budget)


def within_budget(
    records: Sequence[TrialRecord], cfg: StudyConfig, state: FloorState, proposal: Proposal
) -> bool:
    """Whether ``proposal`` may start under the trial budget (see the module docstring).

    ``decision.max_trainings`` counts every training started, at every budget and of either phase.
    A training of the budget check starts while any is left. A training of the bracket starts only
    if the trainings left after it still cover what the check of the failure below the floor may
    need (:func:`check_need`): the current failure's when the proposal is another seed of a candidate
    already trained (the failure's own seeds count towards its check), and the most a new failure
    needs, ``decision.check_reserve``, when it is a new candidate (it may become the failure). So
    the check always fits, unless a confirmation seed turns the failure into a pass and reopens the
    bracket (or, with several workers, a running trial becomes the failure); the check then gets
    what is left, and a check cut short leaves the floor unchecked.
    """
    d = cfg.decision
    if proposal.role in EXTEND_ROLES:
        return True  # evaluates a finished training further: no training
    used = trainings_used(records)
    if state.reason == "budget check":
        return used < d.max_trainings
    budget = proposal.budget
    tried = {knob_key(r.knobs) for r in records if same_budget(r.budget, budget) and r.state in COUNTED}
    if knob_key(proposal.knobs) not in tried:
        need = d.check_reserve
    elif state.lo is None:
        # No failure yet: the check needs nothing if the floor is the space's smallest width, else a
        # new failure's worst case.
        need = 0 if state.closed else d.check_reserve
    else:
        extra = knob_key(proposal.knobs) == knob_key(state.lo.knobs)
        need = check_need(records, cfg, budget, state.lo.knobs, extra_seed=extra)
    return used + 1 + need <= d.max_trainings


def check_need(
    records: Sequence[TrialRecord],
    cfg: StudyConfig,
    budget: float,
    knobs: dict[str, float],
    extra_seed: bool = False,
) -> int:
    """The most trainings the budget check of the failure ``knobs`` (bracketed at ``budget``) can still take.

    Its seeds protocol: ``seeds`` trainings at ``budget x budget_check`` (seed 0, then confirmation
    seeds once it passes), then the failure's missing seeds at ``budget`` (it has at least seed 0);
    those already run or running are not needed again. ``extra_seed``: count one more seed of the
    failure at ``budget`` (the proposal being weighed). 0 with the check off.
    """
    d = cfg.decision
    if d.budget_check == 0:
        return 0
    key = knob_key(knobs)
    at_check = {
        r.seed
        for r in records
        if r.state in COUNTED and knob_key(r.knobs) == key and same_budget(r.budget, budget * d.budget_check)
    }
    at_level = {
        r.seed
        for r in records
        if r.state in COUNTED and knob_key(r.knobs) == key and same_budget(r.budget, budget)
    }
    return max(0, d.seeds - len(at_check)) + max(0, d.seeds - max(1, len(at_level) + int(extra_seed)))


def plan(
    records: Sequence[TrialRecord], cfg: StudyConfig, params_of: Callable[[float], int]
) -> tuple[str, Proposal | None, FloorState]:
    """Next step: ``("run", proposal)``, ``("wait", None)`` (running trials decide) or ``("done", None)``.

    A proposal the trial budget cannot afford (:func:`within_budget`) is not run: the state's reason
    is then ``trial budget spent``.
    """
    state = decide_floor(records, cfg)
    if state.done:
        return "done", None, state
    action, proposal = _propose(records, cfg, params_of, state)
    if proposal is not None and not within_budget(records, cfg, state, proposal):
        state.reason = "trial budget spent"
        active = any(r.state in ("running", "waiting") for r in records)
        return ("wait" if active else "done"), None, state
    return action, proposal, state


def _propose_budget_check(
    records: Sequence[TrialRecord], cfg: StudyConfig, state: FloorState, active_all: list[TrialRecord]
) -> tuple[str, Proposal | None]:
    """The next training of a floor's budget check (``state.reason == "budget check"``)."""
    # The same seeds protocol as the floor: seed 0 with the sequential test, then confirmation
    # seeds; once it passes, the failure below the floor gets its missing seeds too.
    if _check_verdict(state.check, cfg) != "pass":
        if state.check is None:
            busy = [r for r in records if same_budget(r.budget, state.check_budget)]
            busy = [r for r in busy if knob_key(r.knobs) == knob_key(state.lo.knobs)]
            if busy:
                return "wait", None
            return "run", Proposal(dict(state.lo.knobs), 0, "budget_check", state.check_budget)
        action, proposal = next_evidence(state.check, records, cfg, floor=True)
    else:
        # The pass is compared with the failure on equal terms: its seeds too, each in full.
        budget = state.budget
        at = [r for r in records if same_budget(r.budget, budget)]
        used = {r.seed for r in at if knob_key(r.knobs) == knob_key(state.lo.knobs)}
        missing = [s for s in range(cfg.decision.seeds) if s not in used]
        if missing:
            return "run", Proposal(dict(state.lo.knobs), missing[0], "confirm", budget)
        if not state.lo.partial:
            return ("wait" if active_all else "done"), None
        r = state.lo.partial[0]
        action, proposal = "run", Proposal(dict(state.lo.knobs), r.seed, "extend", budget, key=r.key)
    if action == "run":
        return "run", proposal
    return ("wait" if active_all else "done"), None


def _propose(
    records: Sequence[TrialRecord], cfg: StudyConfig, params_of: Callable[[float], int], state: FloorState
) -> tuple[str, Proposal | None]:
    """The next training of an undecided ``state``, the trial budget aside (see :func:`plan`)."""
    active_all = [r for r in records if r.state in ("running", "waiting")]
    if state.reason == "budget check":
        return _propose_budget_check(records, cfg, state, active_all)
    budget = state.budget
    records = [r for r in records if same_budget(r.budget, budget)]
    active = [r for r in records if r.state in ("running", "waiting")]
    low_w, high_w = cfg.space.width
    tried = {(knob_key({"width": r.knobs["width"]}), r.seed) for r in records if "width" in r.knobs}
    busy_widths = sorted(r.knobs["width"] for r in active if "width" in r.knobs)

    def fresh(width: float, seed: int = 0) -> bool:
        return (knob_key({"width": width}), seed) not in tried

    # Anchors open the first bracket; a larger budget's bracket starts from the check that passed.
    for a in cfg.space.first_anchors() if budget == 1.0 else ():
        if fresh(a):
            return "run", Proposal({"width": a}, 0, "anchor")
    lo, hi = state.lo, state.hi
    if state.closed:
        # Decide the undecided edge nearest its flip first (fewest standard errors from the target):
        # a failure below the floor that passes is the new floor, and a floor that fails makes the
        # evidence on the size below it moot. On a tie the failure goes first.
        edges = [(g, floor) for g, floor in ((lo, False), (hi, True)) if g is not None]
        for group, floor in sorted(edges, key=lambda e: (e[0].decided, e[0].margin)):
            action, proposal = next_evidence(group, records, cfg, floor=floor)
            if action == "run":
                return "run", proposal
            if action == "wait":
                return "wait", None
        return ("wait" if active_all else "done"), None
    # The largest width failed: decide it before calling the target out of the space's reach.
    if hi is None and lo is not None and lo.width >= high_w * (1 - 1e-9) and not lo.decided:
        action, proposal = next_evidence(lo, records, cfg)
        return (action, proposal) if action != "ok" else (("wait" if active_all else "done"), None)
    left = lo.width if lo is not None else low_w
    right = hi.width if hi is not None else high_w
    left_p = lo.params if lo is not None else params_of(low_w)
    right_p = hi.params if hi is not None else params_of(high_w)
    # An untested end of the space is probed once the bracket to it is narrow.
    if lo is None and right_p / left_p <= cfg.decision.resolution and fresh(low_w):
        if not any(abs(w - low_w) < 1e-9 for w in busy_widths):
            return "run", Proposal({"width": low_w}, 0, "search", budget)
    if hi is None and right_p / left_p <= cfg.decision.resolution and fresh(high_w):
        if not any(abs(w - high_w) < 1e-9 for w in busy_widths):
            return "run", Proposal({"width": high_w}, 0, "search", budget)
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
            return "run", Proposal({"width": mid}, 0, "search", budget)
    return ("wait" if active_all else "done"), None
