"""Closed-loop evaluation speed with 1 and with N simulator workers, on the same rollouts.

Each worker count gets its own Evaluator; pool start-up (spawn, imports, checkpoint load) is timed
separately from the rollouts. The worker counts run in alternation for ``--repeats`` rounds so that
a change in machine load hits both; the speed-up is the ratio of the summed rollout times. The
outcomes must not depend on the worker count (each episode is seeded by task and init state).
Prints one JSON object.

    .venv/bin/python benchmarks/eval_workers.py runs/t0/checkpoint --tasks tabletop --episodes 4
"""

from __future__ import annotations

import argparse
import json
import os
import time

from capfloor.evaluate import Evaluator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", help="checkpoint dir, or 'expert'")
    parser.add_argument("--tasks", default="tabletop")
    parser.add_argument("--episodes", type=int, default=4, help="init states per task")
    parser.add_argument("--workers", default="1,2")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    pools, startup = {}, {}
    for w in counts:
        t0 = time.perf_counter()
        pools[w] = Evaluator(args.checkpoint, args.tasks, workers=w, progress=False)
        pools[w].run([0], tasks=list(range(min(w, len(pools[w].taskset.tasks)))))  # every worker up
        startup[w] = time.perf_counter() - t0
    times = {w: [] for w in counts}
    outcomes = {}
    loads = [os.getloadavg()[0]]
    for _ in range(args.repeats):
        for w in counts:
            result = pools[w].run(range(args.episodes))
            times[w].append(result.wall_s)
            outcomes[w] = [(e.task_id, e.init_index, e.success, e.length) for e in result.episodes]
            loads.append(os.getloadavg()[0])
    for pool in pools.values():
        pool.close()
    base = counts[0]
    out = {
        "benchmark": "eval_workers",
        "checkpoint": args.checkpoint,
        "tasks": args.tasks,
        "rollouts_per_run": len(outcomes[base]),
        "repeats": args.repeats,
        "cpu_count": os.cpu_count(),
        "rollout_s": times,
        "startup_s": startup,
        "rollouts_per_s": {w: len(outcomes[w]) * len(t) / sum(t) for w, t in times.items()},
        "speedup_vs_first": {w: sum(times[base]) / sum(times[w]) for w in counts},
        "same_outcomes": all(outcomes[w] == outcomes[base] for w in counts),
        "success": sum(o[2] for o in outcomes[base]) / len(outcomes[base]),
        "load_avg": loads,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
