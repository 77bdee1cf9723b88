"""A size decided on its training seeds: one :class:`Group` per candidate and budget, no I/O.

:func:`groups_of` groups finished trials by candidate (one record per training seed: its fullest
evaluation) and decides each with the seed-level test (``capfloor.search.statistics.SeedTest``), or
with the ``pooled`` rule it replaced; :func:`next_evidence` says what an undecided size needs next:
a seed stopped early evaluated on the rest of the init states (an ``extend`` trial, no training;
skipped when no outcome of them could change the size's verdict), or another training seed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from capfloor.common.stats import wilson_interval
from capfloor.configs.study import StudyConfig
from capfloor.configs.train import TrainConfig
from capfloor.search.records import PHASE2_ROLES, Proposal, TrialRecord, knob_key, same_budget
from capfloor.search.statistics import SeedRate, SeedTest, measured_seed_sd, seed_sd_at, updated_seed_sd

__all__ = [
    "Group",
    "assumed_seed_sd",
    "groups_of",
    "next_evidence",
    "phase2_groups",
    "seed_rate",
    "seed_test",
]


@dataclass
class Group:
    """All finished trainings of one candidate (same knobs and budget, different seeds), decided on seeds.

    ``records`` holds one record per training seed (its fullest evaluation). ``status`` is the
    seed-level test's verdict (:class:`~capfloor.search.statistics.SeedTest`) when ``decided``, else
    its leaning (the sign of the likelihood ratio so far); ``confirmed`` when decided on at least
    ``decision.seeds`` seeds, as the floor must be. ``mean``, ``low`` and ``high`` are the seed mean
    and its seed-aware 95% interval, ``seed_sd`` the between-seed SD the test assumed, ``margin``
    the seed mean's distance from the target in standard errors (how far from flipping its leaning).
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
    margin: float = math.inf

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
    before seeds are combined (or, :func:`_settled`, when no outcome of its remaining init states
    changes the verdict); at ``max_seeds`` (``seeds`` for a budget check) the leaning decides.
    ``seeds``: every size's seed rates at this budget (see :func:`seed_test`)."""
    d = cfg.decision
    first = recs[0]
    if d.rule == "pooled":
        return _pooled_group(recs, cfg)
    cap = d.seeds if check else d.max_seeds
    test = seed_test(cfg, first.steps, seeds)
    rates = [seed_rate(r) for r in recs]
    llr = test.llr(rates)
    if len(rates) == 1 or all(s.full for s in rates):
        verdict = _verdict(test, rates, cap)
    else:
        verdict = _settled(test, rates, cap)
    mean, low, high = test.interval(rates)
    se = test.standard_error(rates)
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
        margin=abs(mean - cfg.target) / se if se > 0 else math.inf,
        _target=cfg.target,
    )


def _verdict(test: SeedTest, rates: list[SeedRate], cap: int) -> str | None:
    """The seed test's verdict on ``rates``; at ``cap`` seeds evaluated in full, the leaning's."""
    verdict = test.check(rates)
    if verdict is None and len(rates) >= cap and all(s.full for s in rates):
        verdict = test.final(rates)
    return verdict


def _settled(test: SeedTest, rates: list[SeedRate], cap: int) -> str | None:
    """The verdict of seeds one of which stopped early, if every outcome of its remaining init states
    (evaluated as far as its fullest sibling) gives the same one; else None.

    Evaluating that seed in full cannot change the size's verdict then, so it is not run (on LIBERO a
    20/20 seed's extension to 50 rollouts cost 9 minutes). Under the seeds rule only a size's first
    seed stops early (``capfloor.search.runner.Search``), so there is at most one; with more, None.
    Its rate after ``j`` more successes in ``m`` more rollouts is taken as ``(rate * n + j) / (n +
    m)``: its suites get the rest of their init states in the proportions they had.
    """
    full_n = max((s.n for s in rates if s.full), default=0)
    stopped = [i for i, s in enumerate(rates) if not s.full and s.n < full_n]
    if len(stopped) != 1:
        return None
    (i,) = stopped
    r = rates[i]
    verdicts = {
        _verdict(
            test,
            [*rates[:i], SeedRate(r.seed, (r.rate * r.n + j) / full_n, r.k + j, full_n), *rates[i + 1 :]],
            cap,
        )
        for j in range(full_n - r.n + 1)
    }
    return verdicts.pop() if len(verdicts) == 1 else None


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


def groups_of(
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
    if partial and not group.decided:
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
    return groups_of(records, cfg, None, phase2=True)
