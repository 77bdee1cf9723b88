"""LIBERO rollout speed in the real simulator; prints one JSON object.

- ``step_s``: seconds per env step (physics + both cameras at ``--resolution`` px, software EGL on a
  CPU), and ``physics_step_s`` the same step without cameras, so rendering's share is visible.
- ``reset_s``: seconds per ``reset(i)`` (hard reset: robosuite rebuilds the scene) including the ten
  no-op settle steps.
- ``workers``: for 1 and 2 worker processes (spawned, one env each, one torch/numpy thread), wall
  seconds of ``--rollouts`` rollouts per worker of ``--steps`` small random actions, and the
  rollouts per minute that projects to for full-length failing episodes (``task.max_steps`` steps,
  the worst case an evaluation pays), ``rollouts_per_min_full``.

The machine is shared: ``load_before`` / ``load_after`` are the 1-minute load averages; compare the
1- and 2-worker numbers of one run rather than across runs.

    .venv/bin/python benchmarks/libero_rollout.py --resolution 128 --steps 60 --rollouts 2
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import time

import numpy as np


def _one_worker(args: tuple[str, int, int, int, int, int]) -> dict:
    taskset_name, task_index, resolution, rollouts, steps, seed = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from capfloor.tasksets import get_taskset

    ts = get_taskset(taskset_name)
    task = ts.tasks[task_index]
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    env = ts.make_env(task, resolution=resolution)
    _ = env.raw_env  # build the scene and its EGL context
    make_s = time.perf_counter() - t0
    resets, stepping = [], []
    for r in range(rollouts):
        t = time.perf_counter()
        env.reset(r)
        resets.append(time.perf_counter() - t)
        t = time.perf_counter()
        for _ in range(steps):
            action = np.clip(rng.normal(0.0, 0.3, size=7), -1, 1)
            env.step(action)
        stepping.append((time.perf_counter() - t) / steps)
    env.close()
    return {"make_s": make_s, "reset_s": float(np.mean(resets)), "step_s": float(np.mean(stepping))}


def _physics_step_s(taskset_name: str, task_index: int, steps: int) -> float:
    """The same step with the cameras off (``use_camera_obs=False``), through the raw LIBERO env."""
    from capfloor.tasksets import get_taskset
    from capfloor.tasksets.libero import taskset as lib
    from capfloor.tasksets.libero.sim import import_libero, quiet, suite_benchmark

    ts = get_taskset(taskset_name)
    task = ts.tasks[task_index]
    _, offscreen_env, _ = import_libero()
    suite = suite_benchmark(task.suite)
    with quiet():
        env = offscreen_env(
            bddl_file_name=suite.get_task_bddl_file_path(task.index),
            use_camera_obs=False,
            has_offscreen_renderer=False,
        )
        env.reset()
        env.set_init_state(suite.get_task_init_states(task.index)[0])
    t = time.perf_counter()
    for _ in range(steps):
        env.step(np.asarray(lib.NOOP_ACTION))
    step_s = (time.perf_counter() - t) / steps
    env.close()
    return step_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="libero_object")
    parser.add_argument("--task", type=int, default=0, help="index of the task in the task set")
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--steps", type=int, default=60, help="steps per rollout (measured)")
    parser.add_argument("--rollouts", type=int, default=2, help="rollouts per worker")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()

    from capfloor.tasksets import get_taskset

    max_steps = get_taskset(args.tasks).tasks[args.task].max_steps
    load_before = os.getloadavg()[0]
    physics = _physics_step_s(args.tasks, args.task, args.steps)
    ctx = mp.get_context("spawn")
    per_workers = {}
    for n in args.workers:
        jobs = [(args.tasks, args.task, args.resolution, args.rollouts, args.steps, k) for k in range(n)]
        t = time.perf_counter()
        with ctx.Pool(n) as pool:
            results = pool.map(_one_worker, jobs)
        wall = time.perf_counter() - t
        step_s = float(np.mean([r["step_s"] for r in results]))
        reset_s = float(np.mean([r["reset_s"] for r in results]))
        full_rollout_s = reset_s + max_steps * step_s
        per_workers[str(n)] = {
            "wall_s": round(wall, 1),
            "make_env_s": round(float(np.mean([r["make_s"] for r in results])), 2),
            "reset_s": round(reset_s, 2),
            "step_s": round(step_s, 4),
            "rollouts_per_min_full": round(60.0 * n / full_rollout_s, 2),
        }
    one = per_workers.get("1", next(iter(per_workers.values())))
    print(
        json.dumps(
            {
                "tasks": args.tasks,
                "task": get_taskset(args.tasks).tasks[args.task].name,
                "resolution": args.resolution,
                "cameras": 2,
                "max_steps": max_steps,
                "step_s": one["step_s"],
                "physics_step_s": round(physics, 4),
                "reset_s": one["reset_s"],
                "workers": per_workers,
                "cpus": os.cpu_count(),
                "load_before": round(load_before, 2),
                "load_after": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
