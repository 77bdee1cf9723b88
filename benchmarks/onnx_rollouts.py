"""Per-rollout outcomes of one checkpoint under the PyTorch and the ONNX runtime, against the float
noise of PyTorch itself; prints one JSON object.

    python benchmarks/onnx_rollouts.py runs/t0/checkpoint --tasks tabletop --workers 2

All evaluations use every task of the task set, init states ``0..episodes-1`` (50: all of them), the
same execution strategy and the same per-episode executor seeds. ``identical`` says whether every
ONNX rollout ended as the PyTorch one did (success and length); ``differing`` lists those that did not.

Two fp32 runtimes differ in rounding (1e-6 of an action here), and a rollout whose outcome hangs on
a contact can flip on that. ``baseline`` measures how often that happens within PyTorch alone: the same
checkpoint with its BatchNorms run as separate ops instead of folded into the convs
(``MinervaPolicy.fold_batchnorm = False``: the same function, rounded differently), against the
folded PyTorch run, with a two-sided Fisher exact p of the two counts. ``--no-baseline`` skips it.
"""

from __future__ import annotations

import argparse
import json
import time


def _unfold_batchnorms(worker: dict) -> None:
    """Eval-worker set-up: the loaded policy runs its BatchNorms as separate ops."""
    worker["policy"].fold_batchnorm = False


def _fisher_p(a: int, b: int, n: int) -> float:
    """Two-sided Fisher exact p of ``a`` against ``b`` differing rollouts, each out of ``n``."""
    from scipy.stats import fisher_exact

    return round(float(fisher_exact([[a, n - a], [b, n - b]]).pvalue), 4)


def _differing(reference, episodes, name: str) -> list[dict]:
    ref = {(e.task_id, e.init_index): (e.success, e.length) for e in reference}
    return [
        {
            "task_id": e.task_id,
            "init_index": e.init_index,
            name: [e.success, e.length],
            "torch": list(ref[(e.task_id, e.init_index)]),
        }
        for e in episodes
        if (e.success, e.length) != ref[(e.task_id, e.init_index)]
    ]


def main(argv: list[str] | None = None) -> dict:
    from capfloor.evaluate import Evaluator, evaluate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--tasks", default="tabletop")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--strategy", default="temporal_ensembling")
    parser.add_argument("--baseline", action=argparse.BooleanOptionalAction, default=True)
    args = parser.parse_args(argv)

    results, seconds = {}, {}
    for runtime in ("torch", "onnx"):
        start = time.perf_counter()
        results[runtime] = evaluate(
            args.checkpoint,
            args.tasks,
            args.episodes,
            args.workers,
            args.strategy,
            progress=False,
            runtime=runtime,
        )
        seconds[runtime] = round(time.perf_counter() - start, 1)
    torch_eps = results["torch"].episodes
    differing = _differing(torch_eps, results["onnx"].episodes, "onnx")
    n = results["torch"].n_rollouts
    out = {
        "checkpoint": args.checkpoint,
        "tasks": args.tasks,
        "strategy": args.strategy,
        "rollouts": n,
        "identical": not differing and results["onnx"].n_rollouts == n,
        "n_differing": len(differing),
        "differing": differing,
        "successes": {rt: r.successes for rt, r in results.items()},
        "success_per_task": {
            rt: {str(k): v["successes"] for k, v in r.per_task().items()} for rt, r in results.items()
        },
        "wall_s": seconds,
    }
    if args.baseline:
        start = time.perf_counter()
        with Evaluator(
            args.checkpoint,
            args.tasks,
            args.workers,
            args.strategy,
            progress=False,
            worker_setup=_unfold_batchnorms,
        ) as ev:
            episodes = ev.run(range(args.episodes)).episodes
        seconds["torch_unfolded"] = round(time.perf_counter() - start, 1)
        base = _differing(torch_eps, episodes, "torch_unfolded")
        out["baseline"] = {
            "what": "torch with unfolded BatchNorms against torch (folded)",
            "n_differing": len(base),
            "differing": base,
            "successes": sum(e.success for e in episodes),
            # two-sided Fisher exact test: does ONNX flip more rollouts than rounding alone does?
            "fisher_p_onnx_vs_baseline": _fisher_p(len(differing), len(base), n),
        }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
