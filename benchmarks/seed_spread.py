"""Between-seed spread of closed-loop success at the quick study's budget, per training recipe.

For each size (``--widths``, the search's ``width`` knob) and training seed, this trains the study's
recipe (``studies/tabletop.yaml``: 1,500 steps of batch 32, lr 1e-3, 20 demos per task) with the
weight average on (``TrainConfig.ema``). The average does not touch the training, so one training
gives two recipes on the same seed:

- ``baseline``: today's recipe, the live weights (read back from the run's training state);
- ``ema``: the checkpoint, the weights' moving average (:mod:`capfloor.train.ema`).

``--recipe NAME:field=value,...`` adds a recipe whose trainings change ``TrainConfig`` fields (for
example ``--recipe warmup100:warmup_steps=100`` or ``--recipe lr3e-4:lr=3e-4``); each such training
gives ``NAME`` and ``NAME+ema``; with ``--no-ema`` it trains without the average and gives ``NAME``
alone (half the evaluations; ``baseline`` keeps the average, so an earlier ``--out`` is reused).
Every checkpoint is evaluated on the same init states (``--inits`` per task, all 20 tasks: 100
rollouts at 5), so two recipes of one seed are paired rollout by rollout.

Prints one JSON object: per recipe and size, each seed's success, the seed mean and the between-seed
SD (sample SD over seeds), the SD pooled over sizes, and per recipe against ``baseline`` the mean
paired difference over seeds. Trainings and evaluations are kept in ``--out`` (a rerun skips what is
done)::

    taskset -c 0 env CAPFLOOR_TORCH_THREADS=1 .venv/bin/python benchmarks/seed_spread.py \
        --out runs/seed_spread
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from capfloor.configs.study import load_study
from capfloor.evaluate.evaluator import Evaluator
from capfloor.evaluate.result import EvalResult
from capfloor.search.train_eval import TrainEvalBackend


def _parse_recipe(text: str) -> tuple[str, dict[str, Any]]:
    name, _, fields = text.partition(":")
    changes = {}
    for item in filter(None, fields.split(",")):
        key, _, value = item.partition("=")
        changes[key] = json.loads(value) if value[:1].isdigit() or value in ("true", "false") else value
    if not name or not changes:
        raise SystemExit(f"--recipe {text!r}: use NAME:field=value[,field=value]")
    return name, changes


def _live_checkpoint(run: Path) -> Path:
    """The run's live (not averaged) final weights as a checkpoint of their own, from its state."""
    from safetensors.torch import load_file

    from minerva_models import load_checkpoint, save_checkpoint

    out = run / "checkpoint_live"
    if (out / "config.json").is_file():
        return out
    policy, info = load_checkpoint(run / "checkpoint")
    state = load_file(str(run / "state" / "state.safetensors"))
    policy.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("model.")})
    save_checkpoint(out, policy, task_map=info.task_map, extra={**info.extra, "ema": False})
    return out


def _evaluate(checkpoint: Path, tasks: str, inits: int, workers: int, path: Path) -> EvalResult:
    if path.is_file():
        return EvalResult.from_json(path)
    with Evaluator(checkpoint, tasks, workers=workers, progress=False) as ev:
        result = ev.run(init_indices=list(range(inits)))
    result.save(path)
    return result


def _train_and_evaluate(args, backend, width: float, seed: int, recipe: str, changes: dict) -> dict:
    """One training and its evaluations: ``{recipe: rate, recipe+ema: rate}`` (``{recipe: rate}``
    for a recipe trained without the average, ``--no-ema``)."""
    candidate = backend.describe({"width": width})
    run_dir = Path(args.out) / f"{recipe}-w{width:.3f}-s{seed}"
    ema = recipe == "baseline" or not args.no_ema
    backend.cfg.train.update({"ema": ema, **changes})
    start = time.perf_counter()
    checkpoint = backend.train(candidate, seed, run_dir)
    train_s = time.perf_counter() - start
    out = {"params": candidate.params, "train_s": train_s}
    if ema:
        average = "ema" if recipe == "baseline" else f"{recipe}+ema"
        evaluations = [(recipe, _live_checkpoint(run_dir / "train")), (average, checkpoint)]
    else:
        evaluations = [(recipe, checkpoint)]
    for name, ckpt in evaluations:
        result = _evaluate(ckpt, backend.cfg.tasks, args.inits, args.workers, run_dir / f"eval-{name}.json")
        out[name] = {
            "success": result.overall,
            "rollouts": result.n_rollouts,
            "outcomes": [int(e.success) for e in result.episodes],
        }
        print(f"{name:>16} width {width:.3f} seed {seed}: {result.overall:.3f}", file=sys.stderr)
    return out


def _summarise(runs: list[dict]) -> dict[str, Any]:
    recipes = sorted({k for r in runs for k in r["rates"]})
    by_recipe: dict[str, Any] = {}
    for recipe in recipes:
        sizes, sds = {}, []
        for width in sorted({r["width"] for r in runs}):
            rates = [r["rates"][recipe] for r in runs if r["width"] == width and recipe in r["rates"]]
            params = next(r["params"] for r in runs if r["width"] == width)
            sd = statistics.stdev(rates) if len(rates) > 1 else None
            sds += [sd] if sd is not None else []
            sizes[f"{params / 1e6:.3f}M"] = {
                "width": width,
                "seeds": rates,
                "mean": statistics.mean(rates),
                "sd": sd,
            }
        pooled = (sum(s * s for s in sds) / len(sds)) ** 0.5 if sds else None
        by_recipe[recipe] = {"sizes": sizes, "sd_pooled": pooled}
    # the same size and seed under two recipes: one training (baseline / ema) or two (--recipe)
    rate: dict[tuple[str, float, int], float] = {
        (recipe, r["width"], r["seed"]): value for r in runs for recipe, value in r["rates"].items()
    }
    paired = {}
    for recipe in recipes:
        diffs = [
            value - rate[("baseline", width, seed)]
            for (name, width, seed), value in rate.items()
            if name == recipe and ("baseline", width, seed) in rate
        ]
        if recipe != "baseline" and diffs:
            paired[recipe] = {
                "mean_diff_vs_baseline": statistics.mean(diffs),
                "seeds": len(diffs),
                "higher": sum(d > 0 for d in diffs),
            }
    return {"recipes": by_recipe, "paired": paired}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--study", default="studies/tabletop.yaml")
    parser.add_argument("--widths", default="0.562,0.75", help="width knobs (0.236M and 0.357M here)")
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--inits", type=int, default=5, help="init states per task (5: 100 rollouts)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--recipe", action="append", default=[], help="NAME:field=value,... (repeatable)")
    parser.add_argument(
        "--steps", type=int, default=None, help="override the study's train.steps (smoke runs)"
    )
    parser.add_argument(
        "--no-ema", action="store_true", help="train the --recipe runs without the weight average"
    )
    parser.add_argument(
        "--no-baseline", action="store_true", help="train only the --recipe runs (no paired baseline)"
    )
    parser.add_argument("--out", default="runs/seed_spread")
    args = parser.parse_args()
    recipes = [_parse_recipe(r) for r in args.recipe]
    if not args.no_baseline:
        recipes.insert(0, ("baseline", {}))
    if not recipes:
        raise SystemExit("--no-baseline leaves no recipe: add one with --recipe NAME:field=value")
    runs = []
    for recipe, changes in recipes:
        study = load_study(args.study)
        if args.steps is not None:
            study.train["steps"] = args.steps
        backend = TrainEvalBackend(study)
        for width in [float(w) for w in args.widths.split(",")]:
            for seed in [int(s) for s in args.seeds.split(",")]:
                got = _train_and_evaluate(args, backend, width, seed, recipe, changes)
                rates = {k: v["success"] for k, v in got.items() if isinstance(v, dict)}
                runs.append(
                    {"recipe": recipe, "width": width, "seed": seed, "params": got["params"], "rates": rates}
                )
    print(
        json.dumps(
            {"study": args.study, "inits_per_task": args.inits, "runs": runs, **_summarise(runs)}, indent=1
        )
    )


if __name__ == "__main__":
    main()
