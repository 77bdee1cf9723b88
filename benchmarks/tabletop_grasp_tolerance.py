"""How far off centre a grasp may aim and still succeed, per tabletop object; prints one JSON object.

The scripted expert is run with its view of the target object's position shifted by ``dx`` along x
(depth: towards or away from the robot), so every approach, grasp and placement aims ``dx`` off. A
policy that tracks an object's position to within ``dx`` needs at least this tolerance to succeed.
Cubes and cylinders differ here: fingers closing along y squeeze a round object out along x.

    python benchmarks/tabletop_grasp_tolerance.py                        # object suite, 10 inits
    python benchmarks/tabletop_grasp_tolerance.py --tasks red_cube_to_plate --offsets=-0.02,0.02
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.tabletop import make_tabletop
from capfloor.tasksets.tabletop.expert import run_expert_episode


def _success(taskset, task, dx: float, inits: int) -> int:
    env = taskset.make_env(task, render=False)
    target = task.subgoals[0].obj
    true_pos = env.physics.object_pos
    shift = np.array([dx, 0.0, 0.0])

    def seen_pos(name: str) -> np.ndarray:
        return true_pos(name) + shift if name == target else true_pos(name)

    env.physics.object_pos = seen_pos  # the expert reads positions through the physics object
    expert = taskset.make_expert(env)
    try:
        return sum(run_expert_episode(env, expert, i) for i in range(inits))
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="tabletop_object")
    parser.add_argument("--tasks", default=None, help="comma-separated task names (default: the suite's)")
    parser.add_argument(
        "--offsets",
        default="-0.02,-0.015,-0.01,0,0.01,0.015,0.02",
        help="metres, comma-separated (--offsets=-0.02,0.02 when the first is negative)",
    )
    parser.add_argument("--inits", type=int, default=10, help="evaluation init states per offset")
    args = parser.parse_args()
    try:  # the task set names the valid suites and tasks when one is wrong
        taskset = make_tabletop(suites=[args.suite], tasks=args.tasks.split(",") if args.tasks else None)
    except CapfloorError as exc:
        raise SystemExit(f"error: {exc}") from None
    offsets = [float(x) for x in args.offsets.split(",")]
    t0 = time.perf_counter()
    per_task = {
        task.name: {f"{dx:+.3f}": _success(taskset, task, dx, args.inits) / args.inits for dx in offsets}
        for task in taskset.tasks
    }
    out = {"suite": args.suite, "inits": args.inits, "axis": "x", "per_task": per_task}
    out["seconds"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
