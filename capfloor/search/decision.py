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

import numpy as np

from capfloor.common.stats import wilson_interval
from capfloor.configs.study import StudyConfig
from capfloor.configs.train import TrainConfig
from capfloor.search.statistics import SeedRate, SeedTest, measured_seed_sd, seed_sd_at, updated_seed_sd

__all__ = [
    "FloorState",
    "budget_gain_p",
    "check_need",
    "real_gain",
    "Group",
    "Proposal",
    "TrialRecord",
    "EXTEND_ROLES",
    "PHASE2_ROLES",
    "next_evidence",
    "decide_bracket",
    "decide_floor",
    "knob_key",
    "phase2_groups",
    "plan",
    "assumed_seed_sd",
    "same_budget",
    "trainings_used",
    "within_budget",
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


@dataclass
class Group:
    """All finished trainings of one candidate (same knobs and budget, different seeds), decided on seeds.

    ``records`` holds one record per training seed (its fullest evaluation). ``status`` is the
    seed-level test's verdict (:class:`~capfloor.search.statistics.SeedTest`) when ``decided``, else
    its leaning (the sign of the likelihood ratio so far); ``confirmed`` when decided on at least
    ``decision.seeds`` seeds, as the floor must be. ``mean``, ``low`` and ``high`` are the seed mean
    and its seed-aware 95% interval, ``seed_sd`` the between-seed SD the test assumed.
    """

    knobs: dict[str, float]
    params: int
    records: list[TrialRecord]
    status: str
    confirmed: bool
    budget: float = 1.0
    decided: bool = False
    mean: float = 0.0
    low: float = 0.0
    high: float = 1.0
    seed_sd: float = 0.0
    max_seeds: int = 1

    @property
    def width(self) -> float:
        return self.knobs["width"]

    @property
    def seeds(self) -> list[int]:
        return sorted({r.seed for r in self.records})

    @property
    def rates(self) -> list[SeedRate]:
        return [seed_rate(r) for r in self.records]

    @property
    def partial(self) -> list[TrialRecord]:
        """Seeds whose evaluation stopped early (the rollout test or a hopeless bound)."""
        return [r for r in self.records if r.rule in _EARLY]

    @property
    def seed_sd_measured(self) -> float | None:
        """This size's own between-seed SD (two or more fully evaluated seeds), else None."""
        return measured_seed_sd([self.rates])

    @property
    def pass_fraction(self) -> float:
        """The share of its seeds that reach the target on their own."""
        rates = [r.success or 0.0 for r in self.records]
        return float(np.mean([x >= self._target for x in rates])) if rates else 0.0

    _target: float = field(default=0.0, repr=False)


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


@dataclass(frozen=True)
class Proposal:
    """The next trial to run: fixed knobs, training seed index, why, and its training budget."""

    knobs: dict[str, float]
    seed: int
    role: str
    budget: float = 1.0
    key: str | None = None  # ``extend``: the trial whose training is evaluated further


def seed_rate(r: TrialRecord) -> SeedRate:
    # A seed stopped early by the rollout test (sprt) or a hopeless bound (ucb) is partial; a record
    # without a rule (written by hand, or before rules were stored) counts as a whole evaluation.
    return SeedRate(r.seed, float(r.success or 0.0), int(r.successes), int(r.rollouts), r.rule not in _EARLY)


_EARLY = ("sprt", "ucb")


def assumed_seed_sd(cfg: StudyConfig, steps: float | None) -> float:
    """The between-seed SD a study assumes for a training of ``steps``: ``decision.seed_sd``, else
    the SD measured at that budget (:func:`~capfloor.search.statistics.seed_sd_at`)."""
    d = cfg.decision
    if steps is None:  # a record without its steps: the study's
        steps = cfg.train.get("steps", TrainConfig.__dataclass_fields__["steps"].default)
    return float(d.seed_sd if d.seed_sd is not None else seed_sd_at(steps))


def seed_test(cfg: StudyConfig, steps: float | None, seeds: list[list[SeedRate]] | None = None) -> SeedTest:
    """The seed-level test of a group trained ``steps``. Its SD is the assumed one updated with the
    spread of the study's seeds at that budget (``seeds``, one list per size;
    :func:`~capfloor.search.statistics.updated_seed_sd`)."""
    d = cfg.decision
    sd = updated_seed_sd(assumed_seed_sd(cfg, steps), seeds or [])
    return SeedTest(cfg.target, d.indifference, sd, d.alpha, d.beta)


def _decide_group(
    recs: list[TrialRecord], cfg: StudyConfig, seeds: list[list[SeedRate]] | None = None, check: bool = False
) -> Group:
    """One candidate's seeds decided: the seed-level test on every seed, each evaluated in full
    before seeds are combined; at ``max_seeds`` (``seeds`` for a budget check) the leaning decides.
    ``seeds``: every size's seed rates at this budget (see :func:`seed_test`)."""
    d = cfg.decision
    first = recs[0]
    if d.rule == "pooled":
        return _pooled_group(recs, cfg)
    cap = d.seeds if check else d.max_seeds
    test = seed_test(cfg, first.steps, seeds)
    rates = [seed_rate(r) for r in recs]
    llr = test.llr(rates)
    verdict = None
    if len(rates) == 1 or all(s.full for s in rates):
        verdict = test.check(rates)
        if verdict is None and len(rates) >= cap and all(s.full for s in rates):
            verdict = test.final(rates)
    mean, low, high = test.interval(rates)
    status = verdict or ("pass" if llr >= 0 else "fail")
    decided = verdict is not None
    confirmed = decided and (len(rates) >= d.seeds or d.seeds <= 1)
    return Group(
        dict(first.knobs),
        int(first.params),
        recs,
        status,
        confirmed,
        float(first.budget),
        decided=decided,
        mean=mean,
        low=low,
        high=high,
        seed_sd=test.seed_sd,
        max_seeds=cap,
        _target=cfg.target,
    )


def _pooled_group(recs: list[TrialRecord], cfg: StudyConfig) -> Group:
    """The ``pooled`` rule (before the seed-level test): the first seed's rollout verdict, a single-seed
    failure inside the indifference zone undecided, and ``seeds`` seeds pooled into one rate."""
    d = cfg.decision
    first = recs[0]
    k, n = sum(r.successes for r in recs), sum(r.rollouts for r in recs)
    if len(recs) >= d.seeds and d.seeds > 1:
        status, decided = ("pass" if k / max(1, n) >= cfg.target - d.confirm_margin else "fail"), True
    else:
        status = first.verdict or "fail"
        borderline = status == "fail" and wilson_interval(k, n, 0.95)[1] >= cfg.target - d.indifference
        decided = d.seeds <= 1 or not borderline
    rate = k / max(1, n)
    low, high = wilson_interval(k, n)
    return Group(
        dict(first.knobs),
        int(first.params),
        recs,
        status,
        decided and (len(recs) >= d.seeds or d.seeds <= 1),
        float(first.budget),
        decided=decided,
        mean=rate,
        low=low,
        high=high,
        max_seeds=d.seeds,
        _target=cfg.target,
    )


def _group(
    records: Sequence[TrialRecord], cfg: StudyConfig, budget: float | None = 1.0, phase2: bool = False
) -> list[Group]:
    """Finished trainings grouped by candidate at ``budget`` (None: every budget, one group per pair),
    of the uniform-scaling phase or (``phase2``) of the multi-knob phase, each decided on its seeds."""
    by: dict[tuple, list[TrialRecord]] = {}
    for r in records:
        if budget is not None and not same_budget(r.budget, budget):
            continue
        if (r.role in PHASE2_ROLES) != phase2:
            continue
        if r.state == "complete" and r.success is not None and r.params is not None:
            by.setdefault((knob_key(r.knobs), round(r.budget, 6)), []).append(r)
    per_seed: dict[tuple, list[TrialRecord]] = {}
    for pair, recs in by.items():
        # One record per seed: its fullest evaluation (an ``extend`` trial evaluates the same training on
        # the rest of the init states), the later one on a tie.
        seen: dict[int, TrialRecord] = {}
        for r in sorted(recs, key=lambda r: r.number):
            if r.seed not in seen or r.rollouts >= seen[r.seed].rollouts:
                seen[r.seed] = r
        per_seed[pair] = sorted(seen.values(), key=lambda r: r.seed)
    # The seeds' own spread enters every size's test at the same budget.
    rates = {pair: [seed_rate(r) for r in recs] for pair, recs in per_seed.items()}
    groups = [
        _decide_group(
            recs,
            cfg,
            [v for q, v in rates.items() if q[1] == pair[1]],
            check=any(r.role == "budget_check" for r in by[pair]),  # (an extended seed's first trial too)
        )
        for pair, recs in per_seed.items()
    ]
    return sorted(groups, key=lambda g: (g.params, g.budget))


def next_evidence(
    group: Group, records: Sequence[TrialRecord], cfg: StudyConfig, floor: bool = False
) -> tuple[str, Proposal | None]:
    """What ``group`` needs before it is decided (``floor``: decided on at least ``seeds`` seeds):
    ``("run", proposal)`` (extend a seed's evaluation, or train the next seed), ``("wait", None)`` (one
    is running) or ``("ok", None)``."""
    d = cfg.decision
    key = knob_key(group.knobs)
    mine = [r for r in records if knob_key(r.knobs) == key and same_budget(r.budget, group.budget)]
    if any(r.state in ("running", "waiting") for r in mine):
        return "wait", None
    wanted = not group.decided or (floor and len(group.records) < d.seeds and d.seeds > 1)
    if not wanted:
        return "ok", None
    partial = group.partial if d.rule == "seeds" else []
    phase2 = any(r.role in PHASE2_ROLES for r in group.records)
    if partial and (len(group.records) > 1 or not group.decided):
        r = partial[0]
        role = "multiknob-extend" if phase2 else "extend"
        return "run", Proposal(dict(group.knobs), r.seed, role, group.budget, key=r.key)
    if len(group.records) >= group.max_seeds:
        return "ok", None
    used = {r.seed for r in mine}
    seed = next(s for s in range(len(used) + 1) if s not in used)
    role = "budget_check" if any(r.role == "budget_check" for r in mine) else "confirm"
    return "run", Proposal(dict(group.knobs), seed, "multiknob-confirm" if phase2 else role, group.budget)


def phase2_groups(records: Sequence[TrialRecord], cfg: StudyConfig) -> list[Group]:
    """The multi-knob phase's candidates, grouped like the bracket's (a confirmed group's status pooled)."""
    return _group(records, cfg, None, phase2=True)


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
    for g in _group(records, cfg, None):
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
    groups = _group(records, cfg, budget) if groups is None else groups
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


def _needs_confirmation(group: Group | None, cfg: StudyConfig) -> bool:
    """A failure the seed-level test has not decided yet (its seeds so far lean below the target)."""
    return group is not None and group.status == "fail" and not group.decided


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
    tried = {knob_key(r.knobs) for r in records if same_budget(r.budget, budget) and r.state in _COUNTED}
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


# Trial states that have used (or hold) a training.
_COUNTED = ("complete", "running", "waiting", "fail", "pruned")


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
        if r.state in _COUNTED and knob_key(r.knobs) == key and same_budget(r.budget, budget * d.budget_check)
    }
    at_level = {
        r.seed
        for r in records
        if r.state in _COUNTED and knob_key(r.knobs) == key and same_budget(r.budget, budget)
    }
    return max(0, d.seeds - len(at_check)) + max(0, d.seeds - max(1, len(at_level) + int(extra_seed)))


def trainings_used(records: Sequence[TrialRecord]) -> int:
    keys = set()
    for r in records:
        if r.state in _COUNTED:
            keys.add(r.key if r.key is not None else f"#{r.number}")
    return len(keys)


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


def _propose(
    records: Sequence[TrialRecord], cfg: StudyConfig, params_of: Callable[[float], int], state: FloorState
) -> tuple[str, Proposal | None]:
    """The next training of an undecided ``state``, the trial budget aside (see :func:`plan`)."""
    active_all = [r for r in records if r.state in ("running", "waiting")]
    if state.reason == "budget check":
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
        # Decide an undecided failure below the floor first: if it passes, it is the new floor.
        for group, floor in ((lo, False), (hi, True)):
            if group is None:
                continue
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
