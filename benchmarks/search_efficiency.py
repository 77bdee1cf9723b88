"""How many trainings and rollouts the capacity-floor search needs, against a grid sweep.

The oracle is the paper's scaling curve (68.3% at 0.09M ... 97.45% at 9.66M, piecewise linear in
log10 params), a training-seed offset ``N(0, seed_sd)`` and binomial rollout noise (40 tasks in 4
suites, 50 init states each). Each repeat runs the real search (``capfloor.search.Search`` on an
in-memory Optuna study) with a fresh oracle seed; the grid trains the six presets with three seeds
each and evaluates all 2,000 rollouts. Prints one JSON object.

    .venv/bin/python benchmarks/search_efficiency.py --repeats 200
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

from capfloor.search import PAPER_CURVE, OracleBackend, Search, open_storage
from capfloor.study import DecisionConfig, EvalBudget, SpaceConfig, StudyConfig

TARGET = 0.95


def _oracle(seed: int, seed_sd: float) -> OracleBackend:
    return OracleBackend(oracle_seed=seed, seed_sd=seed_sd)


def _score(backend: OracleBackend, floor_params: float | None) -> tuple[bool, bool]:
    if floor_params is None:
        return False, False
    crossing = backend.crossing(TARGET)
    within = 1 / 1.25 <= floor_params / crossing <= 1.25
    return within, backend.true_success(floor_params) >= 0.94


def run_capfloor(seed: int, seed_sd: float, decision: DecisionConfig, tmp: Path) -> dict:
    backend = _oracle(seed, seed_sd)
    base = backend.base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    cfg = StudyConfig(
        name=f"bench-{seed}",
        tasks="oracle",
        target=TARGET,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=decision,
        seed=seed,
    )
    search = Search(cfg, backend, tmp / f"r{seed}", open_storage(":memory:", tmp))
    state = search.work()
    recs = [r for r in search.records() if r.state == "complete"]
    floor = state.floor.params if state.floor is not None else None
    within, ok = _score(backend, floor)
    return {
        "trainings": len(recs),
        "rollouts": sum(r.rollouts for r in recs),
        "within": within,
        "ok": ok,
        "floor": floor,
        "reason": state.reason,
    }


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


def run_budget_check(seed: int, kind: str, seed_sd: float, decision: DecisionConfig, tmp: Path) -> dict:
    """One search on the budget-bound or capacity-bound oracle; the floor kind it reports."""
    steps, target = BUDGET_ORACLES[kind]
    backend = OracleBackend(oracle_seed=seed, seed_sd=seed_sd, steps=steps)
    base = backend.base_params
    width = (math.sqrt(PAPER_CURVE[0][0] / base), math.sqrt(PAPER_CURVE[-1][0] / base))
    cfg = StudyConfig(
        name=f"budget-{kind}-{seed}",
        tasks="oracle",
        target=target,
        space=SpaceConfig(base="oracle", width=width),
        eval=EvalBudget(batch_inits=5, max_inits=50),
        decision=decision,
        seed=seed,
    )
    search = Search(cfg, backend, tmp / f"b{kind}{seed}", open_storage(":memory:", tmp))
    state = search.work()
    recs = [r for r in search.records() if r.state == "complete"]
    return {
        "kind": state.kind,
        "added": sum(r.budget != 1.0 for r in recs),
        "trainings": len(recs),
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


def main() -> None:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument(
        "--seed-sd",
        type=float,
        default=0.005,
        help="training-seed sd of success (0.005: a +-1 point band is +-2 sd)",
    )
    ap.add_argument("--seeds", type=int, default=3, help="confirmation seeds (--seeds of capfloor search)")
    ap.add_argument("--resolution", type=float, default=1.25)
    ap.add_argument("--decision", default="{}", help="extra DecisionConfig fields as JSON")
    args = ap.parse_args()
    decision = DecisionConfig(
        seeds=args.seeds, resolution=args.resolution, max_trainings=12, **json.loads(args.decision)
    )
    # The grid never retrains at another budget: capfloor.* compares the bracket search alone (the
    # budget check off), capfloor_budget.* measures the check on its own oracles.
    flat = dataclasses.replace(decision, budget_check=0.0)
    start = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        ours = [run_capfloor(i, args.seed_sd, flat, Path(tmp)) for i in range(args.repeats)]
    grid = [run_grid(i, args.seed_sd) for i in range(args.repeats)]
    out = {
        "oracle": {
            "curve": PAPER_CURVE,
            "seed_sd": args.seed_sd,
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
        "capfloor": _summary(ours),
        "grid": _summary(grid),
        "capfloor_reasons": {k: sum(r["reason"] == k for r in ours) for k in {r["reason"] for r in ours}},
        "capfloor_budget": budget_summary(args.repeats, args.seed_sd, decision),
        "seconds": round(time.time() - start, 1),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
