"""The floor decided on training seeds: the seed-level test, seeds evaluated alike, and its error rates."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig, resolve_study
from capfloor.search import OracleBackend, Search, TrialRecord, open_storage
from capfloor.search.decision import decide_floor, plan
from capfloor.search.records import trainings_used
from capfloor.search.seeds import groups_of, next_evidence, seed_rate
from capfloor.search.statistics import RECIPE_SEED_SD_POINTS, SeedRate, SeedTest, seed_sd_at, updated_seed_sd


def _rec(n: int, seed: int, k: int, rollouts: int, rule: str, role: str = "search", key: str | None = None):
    return TrialRecord(
        number=n,
        state="complete",
        key=key or f"{n:04d}",
        knobs={"width": 0.5},
        seed=seed,
        role=role,
        params=122_000,
        successes=k,
        rollouts=rollouts,
        success=k / rollouts,
        verdict="pass" if k / rollouts >= 0.3 else "fail",
        rule=rule,
        steps=1500,
    )


def test_a_seed_stopped_early_is_not_pooled_into_a_pass():
    # make demo on the AVX2 host: seed 0 of the 0.122M stopped by the rollout test at 2/20, seed 1
    # at 36/100. Pooled, 38/120 = 31.7% passed a 30% target; the seeds' mean is 23%.
    cfg = resolve_study(None, "tabletop")
    records = [_rec(0, 0, 2, 20, "sprt"), _rec(1, 1, 36, 100, "budget", "confirm")]
    (group,) = groups_of(records, cfg)
    assert not (group.decided and group.status == "pass")
    assert group.mean == pytest.approx((0.1 + 0.36) / 2)
    # Before the seeds combine, the stopped seed is evaluated on the same init states as its sibling:
    # the same training (its key), no new one.
    action, proposal = next_evidence(group, records, cfg, floor=True)
    assert action == "run" and proposal.role == "extend" and proposal.seed == 0 and proposal.key == "0000"
    # The rule before it passed these counts.
    pooled = resolve_study(None, "tabletop").with_overrides(rule="pooled")
    (old,) = groups_of(records, pooled)
    assert old.decided and old.status == "pass"


def test_the_extended_seed_counts_once_and_decides_with_its_sibling():
    cfg = resolve_study(None, "tabletop")
    records = [
        _rec(0, 0, 2, 20, "sprt"),
        _rec(1, 1, 36, 100, "budget", "confirm"),
        _rec(2, 0, 12, 100, "budget", "extend", key="0000"),
    ]
    (group,) = groups_of(records, cfg)
    assert [r.number for r in group.records] == [2, 1]  # one record per seed (by seed): the fullest
    assert trainings_used(records) == 2
    assert group.mean == pytest.approx(0.24) and not group.partial
    # 12% and 36% (SD ~0.12 assumed at 1,500 steps): not a pass; a third seed is asked for.
    assert group.status == "fail" and not group.decided
    action, proposal = next_evidence(group, records, cfg, floor=True)
    assert action == "run" and proposal.role == "confirm" and proposal.seed == 2


def test_a_stopped_seed_that_cannot_change_the_verdict_is_not_extended():
    # Seed 0 stopped at 20/20 beside seed 1 at 90/100 (target 30%): at its worst (0 of its last 80)
    # seed 0 scores 20% and the size still passes, so its last 80 rollouts are not run.
    cfg = resolve_study(None, "tabletop")
    records = [_rec(0, 0, 20, 20, "sprt"), _rec(1, 1, 90, 100, "budget", "confirm")]
    (group,) = groups_of(records, cfg)
    assert group.decided and group.status == "pass" and group.partial
    assert next_evidence(group, records, cfg, floor=True) == ("ok", None)
    # At 2/20 beside 30/100 the rest of seed 0 decides it either way: it is evaluated.
    records = [_rec(0, 0, 2, 20, "sprt"), _rec(1, 1, 30, 100, "budget", "confirm")]
    (group,) = groups_of(records, cfg)
    assert not group.decided
    action, proposal = next_evidence(group, records, cfg, floor=True)
    assert action == "run" and proposal.role == "extend" and proposal.seed == 0


def test_the_closed_brackets_edge_nearest_its_flip_is_decided_first():
    # The floor's two seeds sit on the target (30%, 32%); the failure below it has one seed stopped at
    # 1/10, far below. A third seed of the floor comes first: if the floor fails, the failure's
    # evidence is moot (the LIBERO run extended such a failure first, 14 minutes of rollouts).
    cfg = resolve_study(None, "tabletop")

    def rec(n: int, width: float, params: int, seed: int, k: int, rollouts: int, rule: str) -> TrialRecord:
        r = _rec(n, seed, k, rollouts, rule, "search" if seed == 0 else "confirm")
        return dataclasses.replace(r, knobs={"width": width}, params=params)

    records = [
        rec(0, 0.1, 33_700, 0, 0, 20, "sprt"),
        rec(1, 1.0, 539_000, 0, 60, 100, "budget"),
        rec(2, 0.6, 236_000, 0, 30, 100, "budget"),
        rec(3, 0.4, 122_000, 0, 1, 10, "sprt"),
        rec(4, 0.6, 236_000, 1, 32, 100, "budget"),
    ]
    action, proposal, state = plan(records, cfg, lambda w: int(539_000 * w * w))
    assert state.closed and state.lo.width == 0.4 and state.hi.width == 0.6
    assert not state.lo.decided and not state.hi.decided and state.hi.margin < state.lo.margin
    assert action == "run" and proposal.knobs == {"width": 0.6} and proposal.seed == 2


def test_seed_sd_follows_the_training_budget_and_the_seeds_seen():
    assert seed_sd_at(1500) == pytest.approx(0.12) and seed_sd_at(12000) == pytest.approx(0.01)
    assert seed_sd_at(1500) > seed_sd_at(3000) > seed_sd_at(12000)
    # The oracle draws the recipe the studies train (lr 2e-3: half the lr-1e-3 spread at 1,500 steps).
    assert OracleBackend(steps=1500).seed_sd_at(1500) == pytest.approx(
        seed_sd_at(1500, RECIPE_SEED_SD_POINTS)
    )
    assert seed_sd_at(1500, RECIPE_SEED_SD_POINTS) == pytest.approx(0.06)
    assert OracleBackend(seed_sd=0.2).seed_sd_at(1500) == 0.2
    agreeing = [[SeedRate(0, 0.95, 1900, 2000), SeedRate(1, 0.951, 1902, 2000)]]
    apart = [[SeedRate(0, 0.93, 1860, 2000), SeedRate(1, 0.70, 1400, 2000)]]
    assert updated_seed_sd(0.005, agreeing) < 0.005
    assert updated_seed_sd(0.005, apart) > 0.05  # seeds 23 points apart are not trusted to agree
    assert updated_seed_sd(0.12, []) == pytest.approx(0.12)


@pytest.mark.parametrize("alpha,beta", [(0.05, 0.05), (0.02, 0.1)])
def test_the_seed_test_keeps_its_error_rates_at_the_assumed_sd(alpha, beta):
    # Seeds drawn at the zone's edges with the assumed SD and 100 rollouts each, added one at a time
    # up to 4 as a size of the bracket gets them: passes at target - zone and failures at target +
    # zone stay within the promised rates (Wald's bounds; a little slack for the 4-seed truncation).
    test = SeedTest(target=0.3, indifference=0.1, seed_sd=0.12, alpha=alpha, beta=beta)
    rng = np.random.default_rng(0)

    def verdict(mean: float) -> str:
        seeds = []
        for s in range(4):
            p = float(np.clip(mean + rng.normal(0, 0.12), 0, 1))
            k = int(rng.binomial(100, p))
            seeds.append(SeedRate(s, k / 100, k, 100))
            v = test.check(seeds)
            if v is not None:
                return v
        return test.final(seeds)

    n = 4000
    false_pass = np.mean([verdict(test.p0) == "pass" for _ in range(n)])
    false_fail = np.mean([verdict(test.p1) == "fail" for _ in range(n)])
    assert false_pass <= alpha + 0.03 and false_fail <= beta + 0.03
    assert test.interval([SeedRate(0, 0.3, 30, 100)])[2] - 0.3 == pytest.approx(
        1.96 * math.sqrt(0.12**2 + 30.5 / 101 * (70.5 / 101) / 100), rel=1e-3
    )


def test_an_early_stopped_seed_is_extended_on_the_same_training(tmp_path):
    # A search on the calibrated oracle (the studies' recipe, seed SD 0.06 at 1,500 steps; the study
    # assumes 0.12): a seed left stopped in a decided size could not have changed its verdict, and
    # an extend trial trained nothing.
    backend = OracleBackend(steps=1500, suites=("a", "b", "c", "d"), tasks_per_suite=5, n_init_states=5)
    cfg = StudyConfig(
        name="seeds",
        tasks="oracle",
        target=0.3,
        space=SpaceConfig(base="oracle", width=(0.1, 1.0), anchors=(0.1, 1.0)),
        eval=EvalBudget(batch_inits=1, max_inits=5),
        decision=DecisionConfig(
            indifference=0.1,
            seeds=2,
            max_seeds=4,
            resolution=2.0,
            max_trainings=12,
            budget_check=0,
            alpha=0.02,
            beta=0.1,
        ),
    )
    search = Search(cfg, backend, tmp_path, open_storage(":memory:", tmp_path))
    state = search.work()
    records = [r for r in search.records() if r.state == "complete"]
    extended = [r for r in records if r.role == "extend"]
    assert extended, "no seed stopped early and was extended (pick another oracle seed)"
    originals = {r.key: r for r in records if r.role != "extend"}
    for r in extended:
        assert r.key in originals and r.rollouts == 100 > originals[r.key].rollouts
    assert trainings_used(records) == len(originals) <= cfg.decision.max_trainings
    test = SeedTest(cfg.target, 0.1, seed_sd_at(1500))
    for g in decide_floor(records, cfg).groups:
        if len(g.records) > 1 and g.decided:
            # A seed left stopped could not have changed the verdict: not at its worst, not at its best.
            for r in g.partial:
                others = [seed_rate(o) for o in g.records if o.seed != r.seed]
                rest = 100 - r.rollouts
                for j in (0, rest):
                    whole = SeedRate(r.seed, (r.success * r.rollouts + j) / 100, r.successes + j, 100)
                    assert test.llr(others + [whole]) * (1 if g.status == "pass" else -1) > 0
    assert state.done and state.floor is not None and len(state.floor.records) >= 2
