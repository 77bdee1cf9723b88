"""A quick scaling curve: train MINERVA at several widths under one budget, evaluate closed loop.

Each width of the base preset trains with the same steps, batch, learning rate and seed (optionally
distilled from ``--teacher``), then rolls out ``--episodes`` init states per task. Runs resume: a
width whose run directory already holds a finished training or evaluation is not redone, so several
processes (one width each) can share ``--out``. Prints one JSON object with every width found there.

    .venv/bin/python benchmarks/tabletop_scaling.py --dataset data/tabletop --widths 0.12,0.24,0.5,1.0 \\
        --steps 1000 --out runs/scaling
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch

from capfloor.evaluate import EvalResult, Evaluator
from capfloor.tasksets import get_taskset
from capfloor.train import TrainConfig, build_model_config, train
from minerva_models import count_parameters, scale_config


def _run_width(args, width: float) -> None:
    ts = get_taskset(args.tasks)
    model = build_model_config(args.model, ts, head=args.head)
    if width != 1.0:
        model = scale_config(model, width=width)
    tag = f"w{width:g}" + ("-distilled" if args.teacher else "") + f"-s{args.seed}"
    run = Path(args.out) / tag
    cfg = TrainConfig(
        tasks=args.tasks,
        dataset=args.dataset,
        model=model,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        teacher=args.teacher,
        checkpoint_every=max(1, args.steps // 4),
    )
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    checkpoint = train(cfg, run / "train", progress=not args.quiet)
    train_s = time.perf_counter() - t0
    eval_path = run / "eval.json"
    if not eval_path.is_file():
        with Evaluator(checkpoint, args.tasks, workers=args.workers, progress=not args.quiet) as ev:
            ev.run(range(args.episodes)).save(eval_path)
    done = json.loads((run / "train" / "done.json").read_text())
    (run / "point.json").write_text(
        json.dumps(
            {
                "width": width,
                "params": count_parameters(model)["total"],
                "teacher": args.teacher,
                "seed": args.seed,
                "train_wall_s_this_call": train_s,
                "train_s": done["train_s"],
                "samples_per_s": done["samples_per_s"],
                "data_wait_share": done["data_wait_share"],
            }
        )
    )


def _collect(out: Path) -> list[dict]:
    points = []
    for point_path in sorted(out.glob("*/point.json")):
        point = json.loads(point_path.read_text())
        result = EvalResult.from_json(point_path.parent / "eval.json")
        lo, hi = result.interval
        point.update(
            run=point_path.parent.name,
            success=result.overall,
            ci95=[lo, hi],
            rollouts=result.n_rollouts,
            eval_wall_s=result.wall_s,
            per_suite={s: [v["successes"], v["n"]] for s, v in result.per_suite().items()},
        )
        points.append(point)
    return sorted(points, key=lambda p: (p["teacher"] is not None, p["params"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--tasks", default="tabletop")
    parser.add_argument("--model", default="minerva-0.5m")
    parser.add_argument("--head", default="l1")
    parser.add_argument("--widths", default="0.12,0.24,0.5,1.0")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--teacher", default=None, help="checkpoint to distil every width from")
    parser.add_argument("--episodes", type=int, default=5, help="init states per task")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1, help="torch threads for training")
    parser.add_argument("--out", default="runs/scaling")
    parser.add_argument("--collect-only", action="store_true")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args()
    if not args.collect_only:
        for width in (float(w) for w in args.widths.split(",")):
            _run_width(args, width)
    print(
        json.dumps(
            {
                "benchmark": "tabletop_scaling",
                "load_avg": os.getloadavg()[0],
                "points": _collect(Path(args.out)),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
