"""Replay a finished search's recorded trials through today's planner: which would it have run?

Each training and evaluation of a study is fixed by its candidate, seed, budget and init states, so
a recorded trial is what the planner gets whenever it asks for that trial again. This feeds the
planner (``capfloor.search.decision.plan``) the recorded trials in the order it asks for them, from
none, and stops when it is done, or when it asks for a trial the run never made (then its answer
cannot be replayed and ``needs`` says which). The JSON gives the trials it asked for, the ones it
left out, and the rollouts and trainings of both; a rollout of an ``extend`` trial counts only for
the init states it added.

    .venv/bin/python benchmarks/replay_planner.py --run-dir runs/libero_cpu --study studies/libero_cpu.yaml

``--study`` is the study file the run was made with (the run's ``study.json`` records its fields).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from capfloor.configs.study import load_study
from capfloor.search import open_storage
from capfloor.search.decision import plan
from capfloor.search.records import EXTEND_ROLES, TrialRecord, knob_key, same_budget
from capfloor.search.storage import records_from_study
from capfloor.search.train_eval import TrainEvalBackend


def _recorded(run_dir: Path) -> list[TrialRecord]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(None, run_dir)
    names = optuna.study.get_all_study_names(storage)
    if len(names) != 1:
        raise SystemExit(f"{run_dir} holds {len(names)} studies, expected one")
    study = optuna.load_study(study_name=names[0], storage=storage)
    return [r for r in records_from_study(study) if r.state == "complete"]


def _added(r: TrialRecord, pool: list[TrialRecord]) -> int:
    """The rollouts ``r`` added: an extend trial replays the batches its training already ran."""
    if r.role not in EXTEND_ROLES:
        return r.rollouts
    before = [o.rollouts for o in pool if o.key == r.key and o.number < r.number]
    return r.rollouts - max(before, default=0)


def _row(r: TrialRecord) -> dict:
    return {
        "number": r.number,
        "role": r.role,
        "params": r.params,
        "seed": r.seed,
        "budget": r.budget,
        "successes": r.successes,
        "rollouts": r.rollouts,
    }


def replay(records: list[TrialRecord], cfg) -> dict:
    backend = TrainEvalBackend(cfg)

    def params_of(width: float) -> int:
        return backend.describe({"width": width}).params

    asked: list[TrialRecord] = []
    needs = None
    while True:
        action, proposal, state = plan(asked, cfg, params_of)
        if action != "run":
            break
        taken = {r.number for r in asked}
        match = [
            r
            for r in records
            if r.number not in taken
            and knob_key(r.knobs) == knob_key(proposal.knobs)
            and r.seed == proposal.seed
            and same_budget(r.budget, proposal.budget)
            and (r.role in EXTEND_ROLES) == (proposal.role in EXTEND_ROLES)
        ]
        if not match:
            needs = {
                "role": proposal.role,
                "knobs": proposal.knobs,
                "seed": proposal.seed,
                "budget": proposal.budget,
            }
            break
        asked.append(min(match, key=lambda r: r.number))
    left = [r for r in records if r.number not in {a.number for a in asked}]
    return {
        "asked": [_row(r) for r in asked],
        "left_out": [_row(r) for r in left],
        "needs": needs,
        "reason": state.reason,
        "floor_params": state.floor.params if state.floor is not None else None,
        "floor_kind": state.kind,
        "rollouts": {
            "asked": sum(_added(r, asked) for r in asked),
            "recorded": sum(_added(r, records) for r in records),
        },
        "trainings": {
            "asked": len({r.key for r in asked if r.role not in EXTEND_ROLES}),
            "recorded": len({r.key for r in records if r.role not in EXTEND_ROLES}),
        },
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run-dir", required=True, help="a finished search's run directory (runs/<study>)")
    ap.add_argument("--study", required=True, help="the study file the run was made with")
    args = ap.parse_args()
    run_dir = Path(args.run_dir)
    out = replay(_recorded(run_dir), load_study(args.study))
    print(json.dumps({"run_dir": str(run_dir), "study": args.study, **out}))


if __name__ == "__main__":
    main()
