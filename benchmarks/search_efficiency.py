"""How many trainings and rollouts the capacity-floor search needs, against a grid sweep.

The oracle is the paper's scaling curve (68.3% at 0.09M ... 97.45% at 9.66M, piecewise linear in
log10 params), a training-seed offset ``N(0, seed_sd)`` and binomial rollout noise (40 tasks in 4
suites, 50 init states each). Each repeat runs the real search (``capfloor.search.Search`` on an
in-memory Optuna study) with a fresh oracle seed; the grid trains the six presets with three seeds
each and evaluates all 2,000 rollouts. Prints one JSON object.

Beside them: ``capfloor_budget.*``, the budget check on a budget-bound and a capacity-bound oracle;
``capfloor_multiknob.*``, the multi-knob phase on an oracle where a head-light split beats the uniform
floor (how often it finds a passing config one resolution step, 20%, below it), with the budget check
on as a user gets it (``capfloor_multiknob_check_off.*``: the same with the check off). Both run the
default trial budget, ``max_trainings`` 16 for the whole study (bracket, check and multi-knob phase
together); ``capfloor.*`` and the peers compare the bracket alone, check off, on 12. And the
plain-Optuna peers ``optuna_gp.*`` / ``optuna_tpe.*``, which minimise log10(params) under the same
constraint with the same trial budget, each evaluation a fixed 200 rollouts (not our sequential
test). ``--parts`` picks what runs (the whole set takes ~30 min on a shared 2-core machine).

The seed rules, on the same repeats (``quick.*`` and ``paper.*``): ``capfloor_seeds`` decides each
size on its training seeds (``decision.rule: seeds``), ``pooled_rule`` pools them (the rule before).
``quick`` is the quick study's protocol (studies/tabletop.yaml's decision: target 0.30, zone 0.1) on
the oracle trained 1,500 steps (20 tasks, 5 inits: 100 rollouts a seed), ``paper`` the paper's
(studies/libero.yaml's decision: target 0.95, zone 0.01, resolution 2; the paper curve at 12,000
steps). The oracle's between-seed SD is the one the studies'
training recipe (lr 2e-3) gave at its steps (``RECIPE_SEED_SD_POINTS``: 0.06 at 1,500, 0.01 at
12,000; ``--seed-sd`` overrides it); the seed test assumes the study's ``decision.seed_sd``, by default
the lr-1e-3 recipe's 0.12 at 1,500 steps (``--assumed-sd`` overrides it; ``--protocol-decision``
changes other fields of both protocols' decision). A search is *right* when its floor's mean over
seeds is at least ``target - indifference / 2`` and it lies within one resolution step of the true
floor; *undecided* when it ends without a floor decision.

    .venv/bin/python benchmarks/search_efficiency.py --repeats 200 --parts quick,paper
    .venv/bin/python benchmarks/search_efficiency.py --parts paper --protocol-decision '{"resolution": 1.25}'
    .venv/bin/python benchmarks/search_efficiency.py --repeats 200
    .venv/bin/python benchmarks/search_efficiency.py --repeats 100 --parts multiknob,multiknob_check_off
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from capfloor.configs.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig, resolve_study
from capfloor.search import PAPER_CURVE, OracleBackend, Search, open_storage
from capfloor.search.records import trainings_used
from capfloor.search.seeds import assumed_seed_sd

TARGET = 0.95


def _oracle(seed: int, seed_sd: float) -> OracleBackend:
    return OracleBackend(oracle_seed=seed, seed_sd=seed_sd)


def _score(backend: OracleBackend, floor_params: float | None) -> tuple[bool, bool]:
    if floor_params is None:
        return False, False
    crossing = backend.crossing(TARGET)
    within = 1 / 1.25 <= floor_params / crossing <= 1.25
    return within, backend.true_success(floor_params) >= 0.94


def _paper_study(name: str, target: float, backend, decision: DecisionConfig, seed: int) -> StudyConfig:
    """The paper's width range on ``backend`` (its smallest to largest preset), 50 inits in batches of 5."""
    base = backend.base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    return StudyConfig(
        name=name,
        tasks="oracle",
        target=target,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=decision,
        seed=seed,
    )


def run_capfloor(seed: int, seed_sd: float, decision: DecisionConfig, tmp: Path) -> dict:
    backend = _oracle(seed, seed_sd)
    cfg = _paper_study(f"bench-{seed}", TARGET, backend, decision, seed)
    search = Search(cfg, backend, tmp / f"r{seed}", open_storage(":memory:", tmp))
    state = search.work()
    recs = [r for r in search.records() if r.state == "complete"]
    floor = state.floor.params if state.floor is not None else None
    within, ok = _score(backend, floor)
    return {
        "trainings": len({r.key for r in recs}),  # an ``extend`` trial evaluates a training again
        "rollouts": sum(r.rollouts for r in recs),
        "within": within,
        "ok": ok,
        "floor": floor,
        "reason": state.reason,
    }


QUICK_STEPS = 1500  # the quick study's training budget (studies/tabletop.yaml)


def _right(backend: OracleBackend, cfg: StudyConfig, state, steps: int) -> bool:
    """The floor's mean over seeds reaches ``target - indifference / 2`` and it lies within one
    resolution step of the true floor at ``steps``."""
    if not state.done or state.floor is None:
        return False
    params = state.floor.params
    mean = backend.true_success(params) * backend.budget_factor(params, steps)
    true = backend.floor_at(cfg.target, steps)
    r = cfg.decision.resolution
    return mean >= cfg.target - cfg.decision.indifference / 2 and 1 / r <= params / true <= r


def _protocol(
    part: str, seed: int, seed_sd: float | None, rule: str, overrides: dict | None = None
) -> tuple[OracleBackend, StudyConfig, int]:
    """The oracle, study and oracle steps of protocol ``part`` under ``rule``; ``overrides``: fields of
    its decision to change (``seed_sd``: the seed test's SD, ``--assumed-sd``)."""
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    if part == "quick":
        quick = resolve_study(None, "tabletop")
        backend = OracleBackend(
            oracle_seed=seed,
            seed_sd=seed_sd,
            steps=QUICK_STEPS,
            suites=("a", "b", "c", "d"),
            tasks_per_suite=5,
            n_init_states=quick.eval.max_inits,
        )
        cfg = StudyConfig(
            name=f"quick-{rule}-{seed}",
            tasks="oracle",
            target=quick.target,
            space=SpaceConfig(base="oracle", width=quick.space.width, anchors=quick.space.anchors),
            eval=quick.eval,
            decision=dataclasses.replace(quick.decision, rule=rule, **overrides),
            seed=seed,
        )
        return backend, cfg, QUICK_STEPS
    backend = OracleBackend(oracle_seed=seed, seed_sd=seed_sd)
    # studies/libero.yaml's decision (3 seeds, resolution 2, 16 trainings), its budget check off: the
    # oracle's space has no decoupled knob, so the multi-knob phase does not run.
    paper = resolve_study(None, "libero").decision
    decision = dataclasses.replace(paper, **{"budget_check": 0.0, **overrides, "rule": rule})
    return backend, _paper_study(f"paper-{rule}-{seed}", TARGET, backend, decision, seed), backend.steps


def run_rule(
    part: str, seed: int, seed_sd: float | None, rule: str, tmp: Path, overrides: dict | None = None
) -> dict:
    """One search of protocol ``part`` (``quick`` or ``paper``) under ``rule`` (see :func:`_protocol`)."""
    backend, cfg, steps = _protocol(part, seed, seed_sd, rule, overrides)
    search = Search(cfg, backend, tmp / cfg.name, open_storage(":memory:", tmp))
    state = search.work()
    recs = [r for r in search.records() if r.state == "complete"]
    return {
        "right": _right(backend, cfg, state, steps),
        "undecided": not state.done,
        "trainings": len({r.key for r in recs}),
        "rollouts": sum(r.rollouts for r in recs),
        "floor": state.floor.params if state.floor is not None else None,
        "seeds_at_floor": len(state.floor.records) if state.floor is not None else 0,
    }


def rules_summary(part: str, repeats: int, seed_sd: float | None, overrides: dict | None = None) -> dict:
    """``capfloor_seeds`` and ``pooled_rule`` on the same repeats (oracle seeds) of one protocol."""
    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key, rule in (("capfloor_seeds", "seeds"), ("pooled_rule", "pooled")):
            rows = [run_rule(part, i, seed_sd, rule, Path(tmp), overrides) for i in range(repeats)]
            out[key] = {
                "right_rate": float(np.mean([r["right"] for r in rows])),
                "undecided_rate": float(np.mean([r["undecided"] for r in rows])),
                "trainings_median": float(np.median([r["trainings"] for r in rows])),
                "trainings_max": int(max(r["trainings"] for r in rows)),
                "rollouts_median": float(np.median([r["rollouts"] for r in rows])),
                "seeds_at_floor_median": float(np.median([r["seeds_at_floor"] for r in rows])),
                "floors": dict(Counter(f"{(r['floor'] or 0) / 1e6:.3g}M" for r in rows).most_common(5)),
            }
    backend, cfg, steps = _protocol(part, 0, seed_sd, "seeds", overrides)
    d = cfg.decision
    out["protocol"] = {
        "target": cfg.target,
        "indifference": d.indifference,
        "alpha": d.alpha,
        "beta": d.beta,
        "seeds": d.seeds,
        "max_seeds": d.max_seeds,
        "resolution": d.resolution,
        "max_trainings": d.max_trainings,
        "budget_check": d.budget_check,
        "oracle_steps": steps,
        "oracle_seed_sd": backend.seed_sd_at(steps),
        "assumed_seed_sd": assumed_seed_sd(cfg, steps),
        "true_floor_params": backend.floor_at(cfg.target, steps),
    }
    return out


def run_grid(seed: int, seed_sd: float) -> dict:
    backend = _oracle(seed, seed_sd)
    floor = None
    trainings = rollouts = 0
    for params, _ in PAPER_CURVE:
        width = math.sqrt(params / backend.base_params)
        cand = backend.describe({"width": width})
        successes = []
        for s in range(3):
            model = backend.train(cand, s, Path("/nonexistent-unused"))  # train_seconds=0 writes nothing
            with backend.evaluator(model) as run:
                counts = run(range(0, backend.n_init_states))
            successes.append(counts.overall)
            trainings += 1
            rollouts += counts.rollouts
        if floor is None and np.mean(successes) >= TARGET:
            floor = cand.params
    within, ok = _score(backend, floor)
    return {"trainings": trainings, "rollouts": rollouts, "within": within, "ok": ok, "floor": floor}


# The budget check's two oracles: the paper family trained 1,500 steps (the tabletop quick budget, where
# doubling the steps moves the floor: budget-bound) and trained out at the curve's 12,000 (where a
# doubled budget changes nothing: capacity-bound). The first cannot reach 95% at all, so it asks 50%.
BUDGET_ORACLES = {"budget_bound": (1500, 0.5), "capacity_bound": (12000, TARGET)}


# The whole study's trainings in the budget-check and multi-knob parts: DecisionConfig's default (the
# bracket gets 16 - check_reserve, 11 with 3 seeds; the check its reserve; the multi-knob phase the rest).
STUDY_MAX_TRAININGS = DecisionConfig().max_trainings


def _check_trainings(recs: list) -> int:
    """Trainings the budget check added: those at another budget, and the checked failure's seeds at
    the study's budget trained after the check began (its missing seeds, run once the check passed),
    each training once (an ``extend`` trial evaluates one again)."""
    checks = [r for r in recs if r.role == "budget_check"]
    if not checks:
        return 0
    first = min(r.number for r in checks)
    knobs = [r.knobs for r in checks]
    late = [r for r in recs if r.budget == 1.0 and r.number > first and r.knobs in knobs]
    return trainings_used([r for r in recs if r.budget != 1.0] + late)


def run_budget_check(seed: int, kind: str, seed_sd: float, decision: DecisionConfig, tmp: Path) -> dict:
    """One search on the budget-bound or capacity-bound oracle; the floor kind it reports."""
    steps, target = BUDGET_ORACLES[kind]
    backend = OracleBackend(oracle_seed=seed, seed_sd=seed_sd, steps=steps)
    cfg = _paper_study(f"budget-{kind}-{seed}", target, backend, decision, seed)
    search = Search(cfg, backend, tmp / f"b{kind}{seed}", open_storage(":memory:", tmp))
    state = search.work()
    recs = [r for r in search.records() if r.state == "complete"]
    return {
        "kind": state.kind,
        "added": _check_trainings(recs),
        "trainings": trainings_used(recs),
        "true_floor_ratio": backend.floor_at(target, steps) / backend.floor_at(target, 2 * steps),
    }


def budget_summary(repeats: int, seed_sd: float, decision: DecisionConfig) -> dict:
    """``capfloor_budget``: how often each oracle's floor gets its true kind, and the check's cost."""
    rows: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in BUDGET_ORACLES:
            rows[kind] = [run_budget_check(i, kind, seed_sd, decision, Path(tmp)) for i in range(repeats)]
    bb, cb = rows["budget_bound"], rows["capacity_bound"]
    return {
        "budget_bound_labelled_rate": float(np.mean([r["kind"] == "budget_bound" for r in bb])),
        "false_budget_bound_rate": float(np.mean([r["kind"] == "budget_bound" for r in cb])),
        "trainings_median": float(np.median([r["added"] for r in bb + cb])),
        "trainings_median_budget_bound": float(np.median([r["added"] for r in bb])),
        "trainings_median_capacity_bound": float(np.median([r["added"] for r in cb])),
        "trainings_max": int(max(r["added"] for r in bb + cb)),
        "study_trainings_max": int(max(r["trainings"] for r in bb + cb)),
        "max_trainings": decision.max_trainings,
        "kinds": {k: dict(Counter(r["kind"] for r in v)) for k, v in rows.items()},
        "oracles": {
            k: {
                "steps": st,
                "target": t,
                "true_floor_moves_x_at_2x_steps": float(np.median([r["true_floor_ratio"] for r in rows[k]])),
            }
            for k, (st, t) in BUDGET_ORACLES.items()
        },
    }


# The multi-knob benchmark's oracle: the head adds little (vision_weight 0.95 against the paper
# calibration's 0.833), so a head-light split reaches the uniform floor's success with ~1/3 fewer
# parameters; target 0.90, where the paper curve is steep enough (18 points a decade) that a config 20%
# below the uniform floor is told from it by the sequential test.
MULTIKNOB_TARGET = 0.90
MULTIKNOB_VISION_WEIGHT = 0.95
MULTIKNOB_HEAD_WIDTH = (0.25, 2.0)


def run_capfloor_multiknob(seed: int, seed_sd: float, decision: DecisionConfig, tmp: Path) -> dict:
    """One search over width and head_width (uniform bracket, then the multi-knob phase)."""
    backend = OracleBackend(oracle_seed=seed, seed_sd=seed_sd, vision_weight=MULTIKNOB_VISION_WEIGHT)
    base = backend.base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    cfg = StudyConfig(
        name=f"bench-mk-{seed}",
        tasks="oracle",
        target=MULTIKNOB_TARGET,
        space=SpaceConfig(base="oracle", width=width, head_width=MULTIKNOB_HEAD_WIDTH),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=decision,
        seed=seed,
    )
    search = Search(cfg, backend, tmp / f"mk{seed}", open_storage(":memory:", tmp))
    search.work()
    mk = search.multiknob()
    recs = [r for r in search.records() if r.state == "complete"]
    floor, uniform = mk.floor, mk.uniform
    true = None
    if floor is not None:
        first = floor.records[0]
        true = backend.success(first.vision_params, first.head_params)
    smaller = floor is not None and uniform is not None and floor.params <= uniform.params / 1.25 * (1 + 1e-9)
    return {
        # An ``extend`` trial evaluates a training again: trainings count the distinct ones.
        "trainings": trainings_used(recs),
        "phase2_trainings": trainings_used([r for r in recs if r.role.startswith("multiknob")]),
        "smaller": smaller,
        "passing": true is not None and true >= MULTIKNOB_TARGET - 0.01,
        "ratio": floor.params / uniform.params if floor is not None and uniform is not None else None,
        "reason": mk.reason,
    }


def _summary_multiknob(rows: list[dict]) -> dict:
    t = [r["trainings"] for r in rows]
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    return {
        "smaller_floor_rate": float(np.mean([r["smaller"] and r["passing"] for r in rows])),
        "floor_true_success_ge_target_minus_1pt_rate": float(np.mean([r["passing"] for r in rows])),
        "floor_vs_uniform_median": float(np.median(ratios)) if ratios else None,
        "trainings_median": float(np.median(t)),
        "trainings_max": int(max(t)),
        "phase2_trainings_median": float(np.median([r["phase2_trainings"] for r in rows])),
        "reasons": {k: sum(r["reason"] == k for r in rows) for k in sorted({r["reason"] for r in rows})},
        "oracle": {
            "target": MULTIKNOB_TARGET,
            "vision_weight": MULTIKNOB_VISION_WEIGHT,
            "head_width": MULTIKNOB_HEAD_WIDTH,
        },
    }


PEER_ROLLOUTS_INITS = 5  # 5 init states x 40 tasks: a fixed 200 rollouts per evaluation


def run_optuna_peer(seed: int, seed_sd: float, sampler: str, trials: int) -> dict:
    """Plain Optuna on the width axis: ``trials`` trainings, each evaluated on a fixed 200 rollouts,
    minimising log10(params) under the constraint ``target - success`` (GPSampler or TPESampler with
    ``constraints_func``); the floor is ``study.best_trial`` (the smallest feasible trial)."""
    import warnings

    import optuna

    backend = _oracle(seed, seed_sd)
    base = backend.base_params
    low, high = math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base)

    def constraints(t: optuna.trial.FrozenTrial) -> tuple[float]:
        return (t.user_attrs["constraint"],)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # GPSampler's constraints_func is deprecated in Optuna 5
        if sampler == "gp":
            smp = optuna.samplers.GPSampler(seed=seed, constraints_func=constraints)
        else:
            smp = optuna.samplers.TPESampler(seed=seed, constraints_func=constraints)
    study = optuna.create_study(direction="minimize", sampler=smp)
    rollouts = 0

    def objective(trial: optuna.Trial) -> float:
        nonlocal rollouts
        cand = backend.describe({"width": trial.suggest_float("width", low, high, log=True)})
        model = backend.train(cand, 0, Path("/nonexistent-unused"))
        with backend.evaluator(model) as run:
            counts = run(range(0, PEER_ROLLOUTS_INITS))
        rollouts += counts.rollouts
        trial.set_user_attr("constraint", TARGET - counts.overall)
        trial.set_user_attr("params", cand.params)
        return math.log10(cand.params)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        study.optimize(objective, n_trials=trials)
    try:
        best = study.best_trial
        floor, found_at = best.user_attrs["params"], best.number + 1
    except ValueError:  # no feasible trial
        floor, found_at = None, trials
    within, ok = _score(backend, floor)
    return {
        "trainings": trials,
        "rollouts": rollouts,
        "within": within,
        "ok": ok,
        "floor": floor,
        "at": found_at,
    }


def _summary(rows: list[dict]) -> dict:
    t = [r["trainings"] for r in rows]
    return {
        "trainings_median": float(np.median(t)),
        "trainings_max": int(max(t)),
        "rollouts_median": float(np.median([r["rollouts"] for r in rows])),
        "floor_within_1_25x_rate": float(np.mean([r["within"] for r in rows])),
        "floor_true_success_ge_94_rate": float(np.mean([r["ok"] for r in rows])),
        "both_rate": float(np.mean([r["within"] and r["ok"] for r in rows])),
    }


def _multiknob_and_peers(args: argparse.Namespace, decision: DecisionConfig, parts: set[str]) -> dict:
    """``capfloor_multiknob.*`` and the plain-Optuna peers ``optuna_gp.*``, ``optuna_tpe.*``."""
    out: dict = {}
    study = dataclasses.replace(decision, max_trainings=STUDY_MAX_TRAININGS)
    # capfloor_multiknob.* measures the default config a user gets: the budget check on, its trainings
    # and the multi-knob phase's drawn from the one trial budget; multiknob_check_off without the check.
    variants = {
        "multiknob": ("capfloor_multiknob", study),
        "multiknob_check_off": ("capfloor_multiknob_check_off", dataclasses.replace(study, budget_check=0.0)),
    }
    for part, (key, dec) in variants.items():
        if part in parts:
            with tempfile.TemporaryDirectory() as tmp:
                rows = [run_capfloor_multiknob(i, args.seed_sd, dec, Path(tmp)) for i in range(args.repeats)]
            out[key] = {
                **_summary_multiknob(rows),
                "budget_check": dec.budget_check,
                "max_trainings": dec.max_trainings,
            }
    if "peers" in parts:
        for name in ("gp", "tpe"):
            rows = [
                run_optuna_peer(i, args.seed_sd, name, decision.max_trainings) for i in range(args.repeats)
            ]
            summary = _summary(rows)
            summary["evaluation"] = f"fixed {PEER_ROLLOUTS_INITS * 40} rollouts"
            summary["trainings_to_floor_median"] = float(np.median([r["at"] for r in rows]))
            out[f"optuna_{name}"] = summary
    return out


def main() -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument(
        "--seed-sd",
        type=float,
        default=None,
        help="training-seed SD of success (default: the measured one at the oracle's steps)",
    )
    ap.add_argument(
        "--assumed-sd",
        type=float,
        default=None,
        help="the seed test's between-seed SD in the quick and paper protocols (default: the study's)",
    )
    ap.add_argument(
        "--protocol-decision",
        default="{}",
        help="DecisionConfig fields to change in the quick and paper protocols, as JSON "
        "(e.g. '{\"resolution\": 2.0}')",
    )
    ap.add_argument("--seeds", type=int, default=3, help="confirmation seeds (--seeds of capfloor search)")
    ap.add_argument("--resolution", type=float, default=1.25)
    ap.add_argument("--decision", default="{}", help="extra DecisionConfig fields as JSON")
    ap.add_argument(
        "--parts",
        default="quick,paper,grid,budget,multiknob,multiknob_check_off,peers",
        help="parts to run beside capfloor.* (quick, paper, grid, budget, multiknob, multiknob_check_off, "
        "peers)",
    )
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    start = time.time()
    rules = {
        part: rules_summary(
            part,
            args.repeats,
            args.seed_sd,
            {**json.loads(args.protocol_decision), "seed_sd": args.assumed_sd},
        )
        for part in ("quick", "paper")
        if part in parts
    }
    decision = DecisionConfig(
        seeds=args.seeds, resolution=args.resolution, max_trainings=12, **json.loads(args.decision)
    )
    # The grid never retrains at another budget: capfloor.* compares the bracket search alone (the
    # budget check off), capfloor_budget.* measures the check on its own oracles.
    flat = dataclasses.replace(decision, budget_check=0.0)
    with tempfile.TemporaryDirectory() as tmp:
        ours = [run_capfloor(i, args.seed_sd, flat, Path(tmp)) for i in range(args.repeats)]
    grid = [run_grid(i, args.seed_sd) for i in range(args.repeats)] if "grid" in parts else []
    out = {
        "oracle": {
            "curve": PAPER_CURVE,
            "seed_sd": args.seed_sd
            if args.seed_sd is not None
            else "the studies' recipe's at the steps (RECIPE_SEED_SD_POINTS)",
            "target": TARGET,
            "true_crossing_params": OracleBackend().crossing(TARGET),
        },
        "repeats": args.repeats,
        "decision": {
            "seeds": decision.seeds,
            "resolution": decision.resolution,
            "indifference": decision.indifference,
            "confirm_margin": decision.confirm_margin,
            "max_trainings": decision.max_trainings,
            "budget_check": decision.budget_check,
        },
        **rules,
        "capfloor": _summary(ours),
        **({"grid": _summary(grid)} if grid else {}),
        "capfloor_reasons": {k: sum(r["reason"] == k for r in ours) for k in {r["reason"] for r in ours}},
    }
    if "budget" in parts:
        study = dataclasses.replace(decision, max_trainings=STUDY_MAX_TRAININGS)
        out["capfloor_budget"] = budget_summary(args.repeats, args.seed_sd, study)
    out.update(_multiknob_and_peers(args, decision, parts))
    out["seconds"] = round(time.time() - start, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
