"""Per-rollout outcomes of one checkpoint under the PyTorch and the ONNX runtime; prints one JSON object.

    python benchmarks/onnx_rollouts.py runs/t0/checkpoint --tasks tabletop --workers 2

Both evaluations use every task of the task set, init states ``0..episodes-1`` (50: all of them), the
same execution strategy and the same per-episode executor seeds; ``identical`` says whether every
rollout ended the same way (success and length), and ``differing`` lists the rollouts that did not.
"""

from __future__ import annotations

import argparse
import json
import time


def main(argv: list[str] | None = None) -> dict:
    from capfloor.evaluate import evaluate

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--tasks", default="tabletop")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--strategy", default="temporal_ensembling")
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
    torch_eps = {(e.task_id, e.init_index): (e.success, e.length) for e in results["torch"].episodes}
    differing = [
        {
            "task_id": e.task_id,
            "init_index": e.init_index,
            "onnx": [e.success, e.length],
            "torch": list(torch_eps[(e.task_id, e.init_index)]),
        }
        for e in results["onnx"].episodes
        if (e.success, e.length) != torch_eps[(e.task_id, e.init_index)]
    ]
    out = {
        "checkpoint": args.checkpoint,
        "tasks": args.tasks,
        "strategy": args.strategy,
        "rollouts": results["torch"].n_rollouts,
        "identical": not differing and results["onnx"].n_rollouts == results["torch"].n_rollouts,
        "differing": differing,
        "successes": {rt: r.successes for rt, r in results.items()},
        "success_per_task": {
            rt: {str(k): v["successes"] for k, v in r.per_task().items()} for rt, r in results.items()
        },
        "wall_s": seconds,
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
