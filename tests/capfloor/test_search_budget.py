"""The budget check: a floor found at the study's steps is retrained at twice the steps and labelled."""

from __future__ import annotations

import math

import pytest

from capfloor.common.errors import CapfloorError
from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
from capfloor.search import PAPER_CURVE, OracleBackend, Search, open_storage
from capfloor.search.decision import check_need
from capfloor.search.records import trainings_used

# These tests are about the budget check's protocol and accounting, not seed noise: seeds agree (SD
# 0.005, drawn by the oracle and assumed by the seed test), so trial counts are the protocol's own.
AGREEING = 0.005


def _study(name: str, target: float, seed: int = 0, **decision) -> StudyConfig:
    decision.setdefault("seed_sd", AGREEING)
    base = OracleBackend().base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    return StudyConfig(
        name=name,
        tasks="oracle",
        target=target,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=DecisionConfig(**decision),
        seed=seed,
    )


def _search(tmp_path, cfg: StudyConfig, backend: OracleBackend) -> Search:
    return Search(cfg, backend, tmp_path, open_storage(":memory:", tmp_path))


def test_a_floor_of_a_short_budget_is_budget_bound(tmp_path):
    # 1,500 steps: the oracle's floor for 50% moves 3x when the steps double.
    backend = OracleBackend(seed_sd=AGREEING, steps=1500, oracle_seed=1)
    search = _search(tmp_path, _study("short", 0.5, seed=1), backend)
    state = search.work()
    assert state.done and state.kind == "budget_bound" and state.budget == 1.0
    assert state.check is not None and state.check.budget == 2.0 and state.check.status == "pass"
    assert state.check.knobs == state.lo.knobs and len(state.check.records) == 3  # the seeds protocol
    # The pass at 2x does not move the 1x floor: the bracket is per budget.
    assert state.floor.params > state.lo.params == state.check.params
    assert all(g.budget == 1.0 for g in state.groups)
    rows = {(t.user_attrs["budget"], t.user_attrs["steps"]) for t in search.study.get_trials()}
    assert rows == {(1.0, 1500), (2.0, 3000)}


def test_a_trained_out_floor_is_capacity_bound(tmp_path):
    # 12,000 steps: the paper curve, where doubling the steps changes nothing.
    search = _search(
        tmp_path, _study("trained-out", 0.95, seed=1), OracleBackend(seed_sd=AGREEING, oracle_seed=1)
    )
    state = search.work()
    assert state.done and state.kind == "capacity_bound"
    assert state.check is not None and state.check.budget == 2.0 and state.check.records
    assert state.check.records[0].steps == 24000


def test_budget_check_off_leaves_the_floor_unchecked(tmp_path):
    search = _search(
        tmp_path,
        _study("off", 0.5, seed=1, budget_check=0),
        OracleBackend(seed_sd=AGREEING, steps=1500, oracle_seed=1),
    )
    state = search.work()
    assert state.done and state.kind == "unchecked" and state.check is None
    assert {t.user_attrs["budget"] for t in search.study.get_trials()} == {1.0}


def test_budget_doublings_search_again_at_the_doubled_budget(tmp_path):
    backend = OracleBackend(seed_sd=AGREEING, steps=1500, oracle_seed=2)
    once = _search(tmp_path / "a", _study("once", 0.5, seed=2), backend).work()
    # Both brackets and both checks draw from one trial budget: 23 trainings here.
    cfg = _study("doubling", 0.5, seed=2, budget_doublings=1, max_trainings=24)
    state = _search(tmp_path / "b", cfg, backend).work()
    assert state.done and state.budget == 2.0 and len(state.levels) == 2
    # The doubled budget's floor lies at or below the 1x failure that passed there, far below the 1x floor.
    assert state.levels[0].floor.params == once.floor.params
    assert state.floor.params <= once.lo.params < once.floor.params
    assert state.floor.params < backend.floor_at(0.5, 1500) / 2
    # Its own check ran at 4x, where the floor moves again (the oracle's 50% floor: 0.4M, 0.13M, 0.05M).
    assert state.kind == "budget_bound" and state.check.budget == 4.0 and state.check.status == "pass"
    assert state.floor.params / 1.25 <= backend.floor_at(0.5, 3000) <= state.floor.params


def test_the_trial_budget_counts_every_budget_and_keeps_the_checks_reserve(tmp_path):
    # The same study as above on 20 trainings for the whole study (it needs 23).
    backend = OracleBackend(seed_sd=AGREEING, steps=1500, oracle_seed=2)
    cfg = _study("doubling-capped", 0.5, seed=2, budget_doublings=1, max_trainings=20)
    search = _search(tmp_path, cfg, backend)
    state = search.work()
    trials = search.study.get_trials()
    # The 2x bracket began; its trainings and the 1x ones share the budget, so it stopped where a new
    # candidate would have left its budget check fewer than the 2 x 3 - 1 = 5 trainings it may need.
    assert any(t.user_attrs["budget"] == 2.0 and t.user_attrs["role"] == "search" for t in trials)
    assert cfg.decision.check_reserve == 5
    assert len(trials) + 1 + cfg.decision.check_reserve > cfg.decision.max_trainings >= len(trials)
    assert not state.done and state.budget == 2.0 and state.reason == "trial budget spent"
    assert state.levels[0].kind == "budget_bound"  # the first level's check ran in full


def test_the_bracket_leaves_the_budget_check_its_trainings(tmp_path):
    # A budget-bound floor whose bracket closes in 7 trainings and whose check takes all 5 of its
    # reserve (3 seeds at 2x, then the failure's 2 missing seeds at 1x): 12 fit exactly. (Trainings,
    # not trials: an ``extend`` trial evaluates a finished training further.)
    backend = OracleBackend(seed_sd=AGREEING, steps=1500, oracle_seed=2)
    search = _search(tmp_path, _study("exact", 0.5, seed=2, max_trainings=12), backend)
    state = search.work()
    assert state.done and state.kind == "budget_bound"
    assert trainings_used(search.records()) == 12
    # One fewer, and the bracket stops before it closes: no check starts that could not finish.
    search = _search(tmp_path / "b", _study("short", 0.5, seed=2, max_trainings=11), backend)
    state = search.work()
    assert not state.done and state.reason == "trial budget spent" and state.kind == "unchecked"
    # It stopped where the next training would have left the check of the failure below the floor
    # fewer trainings than it may need (the failure's own seeds count towards its check).
    used, need = (
        trainings_used(search.records()),
        check_need(search.records(), search.cfg, 1.0, state.lo.knobs),
    )
    assert used + need <= 11 < used + 1 + need
    assert {t.user_attrs["budget"] for t in search.study.get_trials()} == {1.0}


def _rec(n: int, width: float, success: float, verdict: str, seed: int = 0, budget: float = 1.0):
    from capfloor.search import TrialRecord

    return TrialRecord(
        number=n,
        state="complete",
        key=f"{n:04d}",
        knobs={"width": width},
        seed=seed,
        role="budget_check" if budget != 1.0 and seed == 0 else ("search" if seed == 0 else "confirm"),
        params=int(1e5 * width**2),
        successes=round(success * 200),
        rollouts=200,
        success=success,
        verdict=verdict,
        budget=budget,
    )


def test_the_failures_own_seeds_count_towards_its_check():
    from capfloor.search import Proposal, decide_floor
    from capfloor.search.decision import check_need, within_budget

    cfg = StudyConfig(
        name="pure",
        tasks="oracle",
        target=0.9,
        space=SpaceConfig(base="oracle", width=(0.1, 2.0)),
        decision=DecisionConfig(seeds=3, resolution=1.25, max_trainings=9),
    )
    # A closed bracket: the failure 0.9 (one seed), the floor 1.0 awaiting its confirmation seeds.
    records = [_rec(0, 0.1, 0.0, "fail"), _rec(1, 2.0, 1.0, "pass"), _rec(2, 0.9, 0.5, "fail")]
    records.append(_rec(3, 1.0, 0.95, "pass"))
    state = decide_floor(records, cfg)
    assert state.closed and state.lo.width == 0.9 and not state.done
    # Its check may take 3 seeds at 2x and then the failure's 2 missing seeds at 1x.
    assert check_need(records, cfg, 1.0, {"width": 0.9}) == 5
    assert check_need(records, cfg, 1.0, {"width": 0.9}, extra_seed=True) == 4
    # 4 used of 9: a confirmation of the floor would leave the check 4, one of the failure 5 (it is one).
    assert not within_budget(records, cfg, state, Proposal({"width": 1.0}, 1, "confirm"))
    assert within_budget(records, cfg, state, Proposal({"width": 0.9}, 1, "confirm"))
    assert not within_budget(records, cfg, state, Proposal({"width": 0.95}, 0, "search"))  # a new failure
    # Once the check ran its first seed at 2x (and failed), what is left of it shrinks.
    records.append(_rec(4, 0.9, 0.5, "fail", budget=2.0))
    assert check_need(records, cfg, 1.0, {"width": 0.9}) == 4
    off = cfg.with_overrides(budget_check=0.0)
    assert check_need(records, off, 1.0, {"width": 0.9}) == 0


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("budget_check", 1.0, "budget_check=1.0"),
        ("budget_check", -2, "budget_check=-2"),
        ("budget_doublings", -1, "budget_doublings=-1"),
        ("budget_doublings", 1.5, "budget_doublings=1.5"),
        ("multiknob_step", 1.0, "multiknob_step=1.0 .must be a parameter ratio > 1"),
        ("multiknob_step", "fine", "multiknob_step='fine'"),
        ("max_trainings", 5, "max_trainings=5 leaves the bracket no training beside the budget check's 5"),
    ],
)
def test_bad_budget_check_settings_are_one_line_errors(field, value, match):
    from capfloor.configs.study import study_from_dict

    data = {"name": "x", "tasks": "oracle", "target": 0.5, "decision": {field: value}}
    with pytest.raises(CapfloorError, match=match) as info:
        study_from_dict(data, source="bad.yaml")
    assert "\n" not in str(info.value) and str(info.value).startswith("bad.yaml:")


def test_with_no_floor_the_largest_candidate_is_checked(tmp_path):
    # 1,500 steps: nothing reaches 70% (9.66M: 65%); at 3,000 steps the largest candidate does.
    short = _search(
        tmp_path / "a",
        _study("out-of-budget", 0.7, seed=3),
        OracleBackend(seed_sd=AGREEING, steps=1500, oracle_seed=3),
    )
    state = short.work()
    assert state.done and state.floor is None and "no candidate" in state.reason
    assert state.kind == "budget_bound" and state.check.knobs == state.lo.knobs
    assert state.lo.params == max(g.params for g in state.groups)
    # Trained out, 99.9% is beyond every size: capacity-bound.
    out = _search(
        tmp_path / "b", _study("out-of-reach", 0.999, seed=3), OracleBackend(seed_sd=AGREEING, oracle_seed=3)
    ).work()
    assert out.done and out.floor is None and out.kind == "capacity_bound"
