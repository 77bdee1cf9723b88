"""The multi-knob phase: pure decisions on hand-made trial records, then a whole search on the oracle."""

from __future__ import annotations

import math

import pytest

from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig
from capfloor.search import OracleBackend, Search, TrialRecord, decide_floor, open_storage
from capfloor.search.multiknob import gp_suggest, multiknob_state, next_multiknob, verdict_constraint
from capfloor.search.report import build_report, to_markdown


def _cfg(head_width=(0.25, 2.0), **decision) -> StudyConfig:
    kw = {
        "seeds": 2,
        "resolution": 1.25,
        "max_trainings": 16,
        "multiknob_patience": 2,
        "budget_check": 0,
        # The hand-made seeds below agree within a point: the protocol is the subject, not seed noise.
        "seed_sd": 0.005,
        **decision,
    }
    return StudyConfig(
        name="mk",
        tasks="oracle",
        target=0.9,
        space=SpaceConfig(base="oracle", width=(0.1, 2.0), head_width=head_width),
        decision=DecisionConfig(**kw),
    )


def _params(knobs: dict[str, float]) -> int:
    # 60% vision scaling with width**2, 40% head scaling with (width * head_width)**2
    w = knobs["width"]
    return int(1e5 * w**2 * (0.6 + 0.4 * knobs.get("head_width", 1.0) ** 2))


def _rec(n, knobs, success, verdict, role="search", seed=0, rollouts=200, budget=1.0) -> TrialRecord:
    params = _params(knobs)
    return TrialRecord(
        number=n,
        state="complete",
        key=f"{n:04d}",
        knobs=dict(knobs),
        seed=seed,
        role=role,
        params=params,
        vision_params=int(1e5 * knobs["width"] ** 2 * 0.6),
        head_params=params - int(1e5 * knobs["width"] ** 2 * 0.6),
        successes=round(success * rollouts),
        rollouts=rollouts,
        success=success,
        verdict=verdict,
        budget=budget,
    )


def _phase1() -> list[TrialRecord]:
    """A decided uniform floor at width 1.0 (1e5 params, two seeds), the largest failure at 0.9."""
    return [
        _rec(0, {"width": 0.1}, 0.0, "fail", "anchor"),
        _rec(1, {"width": 2.0}, 1.0, "pass", "anchor"),
        _rec(2, {"width": 0.9}, 0.5, "fail"),
        _rec(3, {"width": 1.0}, 0.95, "pass"),
        _rec(4, {"width": 1.0}, 0.95, "pass", "confirm", seed=1),
    ]


def _no_sampler(records, cfg):
    raise AssertionError("the probes come before the sampler")


def test_verdict_constraint_has_the_sign_of_the_verdict():
    assert verdict_constraint(0.95, "pass", 0.9) == pytest.approx(-0.05)
    assert verdict_constraint(0.89, "pass", 0.9) == 0.0  # a pass inside the indifference zone is feasible
    assert verdict_constraint(0.5, "fail", 0.9) == pytest.approx(0.4)
    assert verdict_constraint(0.91, "fail", 0.9) > 0  # a fail is infeasible whatever its point estimate


def test_first_proposal_is_a_head_light_probe_one_resolution_step_below_the_floor():
    cfg = _cfg()
    action, proposal, state = next_multiknob(_phase1(), cfg, _params, _no_sampler)
    assert state.uniform is not None and state.uniform.params == 100000
    assert action == "run" and proposal.role == "multiknob-probe" and proposal.seed == 0
    assert proposal.knobs["head_width"] == 0.25
    cap = 100000 / 1.25
    assert 0.97 * cap <= _params(proposal.knobs) <= cap


@pytest.mark.parametrize(
    ("decision", "step", "step_at_1_5"),
    [({"resolution": 2.0}, 2.0, 1.5), ({"resolution": 2.0, "multiknob_step": 1.25}, 1.25, 1.25)],
)
def test_the_probe_is_cut_one_multiknob_step_below_the_floor_which_defaults_to_the_resolution(
    decision, step, step_at_1_5
):
    # A coarse bracket (2x, studies/libero.yaml) with a finer phase-2 step: the probe is cut 1.25x
    # below the floor, not 2x; without multiknob_step it follows the resolution.
    cfg = _cfg(**decision)
    assert cfg.decision.probe_step == step
    # the default follows a later change of the resolution (--resolution on the command line)
    assert cfg.with_overrides(resolution=1.5).decision.probe_step == step_at_1_5
    action, proposal, _ = next_multiknob(_phase1(), cfg, _params, _no_sampler)
    assert action == "run" and proposal.role == "multiknob-probe"
    cap = 100000 / step
    assert 0.97 * cap <= _params(proposal.knobs) <= cap


def test_the_phase_starts_once_the_budget_check_has_decided_the_floor():
    cfg = _cfg(budget_check=2.0)
    records = _phase1()
    action, _, state = next_multiknob(records, cfg, _params, _no_sampler)
    assert action == "done" and state.uniform is None  # the check of width 0.9 at 2x has not run
    records.append(_rec(5, {"width": 0.9}, 0.5, "fail", "budget_check", budget=2.0))
    action, proposal, state = next_multiknob(records, cfg, _params, _no_sampler)
    assert state.uniform is not None and state.uniform.params == 100000
    assert action == "run" and proposal.role == "multiknob-probe" and proposal.budget == 1.0


def test_a_passing_proposal_is_confirmed_then_is_the_floor_beside_the_uniform_one():
    cfg = _cfg()
    records = _phase1()
    _, probe, _ = next_multiknob(records, cfg, _params, _no_sampler)
    # 2,000 rollouts a seed: two seeds at 93% and 92% decide a pass over target 90% (200 would not).
    records.append(_rec(5, probe.knobs, 0.93, "pass", "multiknob-probe", rollouts=2000))
    action, confirm, state = next_multiknob(records, cfg, _params, _no_sampler)
    assert state.pending is not None and state.best is None
    assert action == "run" and confirm.role == "multiknob-confirm" and confirm.seed == 1
    assert confirm.knobs == probe.knobs
    records.append(_rec(6, probe.knobs, 0.92, "pass", "multiknob-confirm", seed=1, rollouts=2000))
    state = multiknob_state(records, cfg)
    assert state.best is not None and state.floor is state.best
    assert state.floor.params <= state.uniform.params / 1.25
    summary = state.summary()
    assert summary["uniform_floor"]["params"] == 100000
    assert summary["floor"]["knobs"]["head_width"] == 0.25
    assert summary["floor"]["head_params"] < summary["uniform_floor"]["head_params"]
    assert summary["lines"][0].startswith("multi-knob floor: 0.08M")
    assert summary["lines"][1].startswith("uniform-scaling floor: 0.1M")
    # the uniform bracket does not move: phase-2 candidates never enter it
    uniform = decide_floor(records, cfg)
    assert uniform.hi.params == 100000 and uniform.lo.knobs == {"width": 0.9}


def test_a_failed_confirmation_is_no_floor_and_counts_against_patience():
    cfg = _cfg(multiknob_patience=1)
    records = _phase1()
    _, probe, _ = next_multiknob(records, cfg, _params, _no_sampler)
    # 2,000 rollouts a seed: two seeds at 93% and 92% decide a pass over target 90% (200 would not).
    records.append(_rec(5, probe.knobs, 0.93, "pass", "multiknob-probe", rollouts=2000))
    records.append(_rec(6, probe.knobs, 0.70, "fail", "multiknob-confirm", seed=1))
    state = multiknob_state(records, cfg)
    assert state.best is None and state.floor is state.uniform
    assert state.done and "without a smaller floor" in state.reason


def test_a_leaning_pass_gets_no_seed_beyond_the_trial_budget():
    # Phase 1 drew 5 trainings, the probe and its first confirmation 2 more: the budget of 7 is spent
    # while the two seeds (93%, 88%) cannot yet decide. A third seed would be an 8th training.
    cfg = _cfg(max_trainings=7)
    records = _phase1()
    _, probe, _ = next_multiknob(records, cfg, _params, _no_sampler)
    records.append(_rec(5, probe.knobs, 0.93, "pass", "multiknob-probe", rollouts=2000))
    records.append(_rec(6, probe.knobs, 0.88, "fail", "multiknob-confirm", seed=1, rollouts=2000))
    wider = _cfg(max_trainings=8)
    action, proposal, state = next_multiknob(records, wider, _params, _no_sampler)
    assert action == "run" and proposal.role == "multiknob-confirm" and proposal.seed == 2
    action, proposal, state = next_multiknob(records, cfg, _params, _no_sampler)
    assert action == "done" and proposal is None and state.reason == "trial budget spent"
    assert state.floor is state.uniform and state.best is None


def test_after_the_probes_the_sampler_proposes_and_its_width_is_cut_to_one_step_below():
    cfg = _cfg()
    records = _phase1()
    _, probe, _ = next_multiknob(records, cfg, _params, _no_sampler)
    records.append(_rec(5, probe.knobs, 0.5, "fail", "multiknob-probe"))
    asked = []

    def suggest(recs, c):
        asked.append(len(recs))
        return {"width": 1.5, "head_width": 0.5}  # above the floor: must be cut down

    action, proposal, state = next_multiknob(records, cfg, _params, suggest)
    assert asked == [len(records)] and state.since_improvement == 1
    assert action == "run" and proposal.role == "multiknob"
    assert proposal.knobs["head_width"] == 0.5 and proposal.knobs["width"] < 1.5
    assert _params(proposal.knobs) <= 100000 / 1.25
    records.append(_rec(6, proposal.knobs, 0.5, "fail", "multiknob"))
    action, _, state = next_multiknob(records, cfg, _params, suggest)
    assert action == "done" and state.reason == "2 proposals without a smaller floor"


def test_the_phase_stops_when_the_budget_could_not_confirm_a_pass():
    cfg = _cfg(max_trainings=6)  # 5 used, 2 seeds needed to confirm
    action, proposal, state = next_multiknob(_phase1(), cfg, _params, _no_sampler)
    assert action == "done" and proposal is None and state.reason == "trial budget spent"


def test_no_decoupled_knobs_or_no_patience_means_no_phase():
    for cfg in (_cfg(head_width=None), _cfg(multiknob_patience=0)):
        action, _, state = next_multiknob(_phase1(), cfg, _params, _no_sampler)
        assert action == "done" and state.floor is state.uniform and state.uniform.params == 100000


def test_gp_suggest_is_a_function_of_the_records_and_stays_in_the_space():
    cfg = _cfg()
    records = _phase1()
    _, probe, _ = next_multiknob(records, cfg, _params, _no_sampler)
    records.append(_rec(5, probe.knobs, 0.5, "fail", "multiknob-probe"))
    first = gp_suggest(records, cfg)
    assert first == gp_suggest(records, cfg)  # a resumed search or a second worker proposes the same
    assert set(first) == {"width", "head_width"}
    assert 0.9 <= first["width"] <= 2.0  # not below the largest failing uniform width
    assert 0.25 <= first["head_width"] <= 2.0


def _oracle_search(tmp_path, oracle_seed: int) -> tuple[OracleBackend, StudyConfig, Search]:
    # The head adds little in this oracle: a head-light split reaches the uniform floor's success
    # with about a third fewer parameters. The default decision: 3 seeds, the budget check on, 16
    # trainings for the whole study.
    backend = OracleBackend(oracle_seed=oracle_seed, vision_weight=0.95)
    width = (math.sqrt(0.09e6 / backend.base_params), math.sqrt(9.66e6 / backend.base_params))
    cfg = StudyConfig(
        name="mk-oracle",
        tasks="oracle",
        target=0.9,
        space=SpaceConfig(base="oracle", width=width, head_width=(0.25, 2.0)),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=DecisionConfig(seeds=3, resolution=1.25, max_trainings=16, multiknob_patience=2),
        seed=oracle_seed,
    )
    return backend, cfg, Search(cfg, backend, tmp_path, open_storage(":memory:", tmp_path))


def test_search_finds_a_head_light_floor_below_the_uniform_one(tmp_path):
    backend, cfg, search = _oracle_search(tmp_path, 0)
    search.work()
    state = search.multiknob()
    assert state.done and state.uniform is not None and state.best is not None
    assert state.floor.params <= state.uniform.params / 1.25
    assert state.floor.knobs["head_width"] < 1.0 and state.floor.confirmed
    first = state.floor.records[0]
    assert backend.success(first.vision_params, first.head_params) >= cfg.target - 0.01
    trials = search.study.get_trials()
    assert len({t.user_attrs["resume_key"] for t in trials}) <= cfg.decision.max_trainings
    # the report shows the floor of either phase with its split, and the uniform one beside it
    md = to_markdown(build_report(cfg, search.records()))
    assert f"multi-knob floor: {state.floor.params / 1e6:.3g}M (vision" in md
    assert f"uniform-scaling floor: {state.uniform.params / 1e6:.3g}M" in md
    # phase 1 scales uniformly (the sampler no longer fills head_width); phase 2 sets it
    for t in trials:
        phase2 = t.user_attrs["role"].startswith("multiknob")
        assert set(t.params) == ({"width", "head_width"} if phase2 else {"width"})


def test_bracket_check_and_phase_2_share_one_trial_budget(tmp_path):
    # Whatever the seeds do (oracle 2 spends the budget on the bracket and its check), the study trains
    # at most max_trainings models in all, the bracket leaves the check its reserve, and a search out
    # of trainings starts no phase 2.
    for oracle_seed in (2, 4):
        _, cfg, search = _oracle_search(tmp_path / str(oracle_seed), oracle_seed)
        search.work()
        records = sorted(search.records(), key=lambda r: r.number)
        assert len({r.key for r in records}) <= cfg.decision.max_trainings
        first_check = next(r.number for r in records if r.role == "budget_check")
        bracket = {r.key for r in records if r.number < first_check}  # trainings, not ``extend`` trials
        assert len(bracket) <= cfg.decision.max_trainings - cfg.decision.check_reserve
        spent = search.state().reason == "trial budget spent"
        assert spent or oracle_seed != 2  # oracle 2 exercises the out-of-trainings branch
        if spent:
            assert not any(r.role.startswith("multiknob") for r in records)
