"""Tabletop speed and expert quality; prints one JSON object.

- ``env``: env steps per second with both 64 px cameras rendering, pinned to one core (expert actions,
  so contacts and grasps are exercised), and the split into physics and rendering.
- ``expert``: scripted-expert success over all 50 evaluation init states of every task (noise-free, as
  evaluation runs it) and with the demo noise.
- ``dataset``: wall time to write the default demo dataset with ``capfloor.demos.record_demos``.

    python benchmarks/tabletop_env.py                       # everything (minutes: writes the dataset)
    python benchmarks/tabletop_env.py --skip-write          # env speed + expert table only
    python benchmarks/tabletop_env.py --episodes-per-task 5 # a smaller dataset
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from capfloor.demos import DEFAULT_EPISODES_PER_TASK, DEFAULT_NOISE, record_demos
from capfloor.tasksets import get_taskset
from capfloor.tasksets.tabletop.expert import run_expert_episode


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def env_speed(taskset, steps: int) -> dict:
    """Steps/s on one core with both cameras, over tasks of every suite."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    physics_s = render_s = 0.0
    done_steps = 0
    per_task = max(1, steps // len(taskset.tasks))
    started, cpu_started = time.perf_counter(), time.process_time()
    for task in taskset.tasks:
        env = taskset.make_env(task)
        expert = taskset.make_expert(env, noise=DEFAULT_NOISE, seed=0)
        obs, episode, n = env.reset(0), 0, 0
        expert.reset()
        while n < per_task:
            action = expert.act(obs)
            t0 = time.perf_counter()
            env.physics.apply(action)
            t1 = time.perf_counter()
            obs = env.observe()
            render_s += time.perf_counter() - t1
            physics_s += t1 - t0
            env.steps += 1
            n += 1
            if env.success() or env.steps >= task.max_steps:
                episode += 1
                obs = env.reset(episode)
                expert.reset()
        done_steps += n
        env.close()
    # Time everything the loop did (expert, predicate, resets included), not only physics + render.
    total = time.perf_counter() - started
    cpu = time.process_time() - cpu_started
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    return {
        "steps": done_steps,
        "steps_per_s": round(done_steps / total, 1),
        # Wall time counts other processes' use of the core; CPU time is this process alone.
        "steps_per_cpu_s": round(done_steps / cpu, 1),
        "physics_ms": round(1e3 * physics_s / done_steps, 3),
        "render_ms": round(1e3 * render_s / done_steps, 3),
        "cores": 1,
    }


def expert_table(taskset, noise: float, n_init: int) -> dict:
    rows = {}
    for task in taskset.tasks:
        env = taskset.make_env(task, render=False)
        expert = taskset.make_expert(env, noise=noise, seed=task.task_id)
        wins, lengths = 0, []
        for i in range(n_init):
            wins += run_expert_episode(env, expert, i)
            lengths.append(env.steps)
        env.close()
        rows[task.name] = {"success": wins / n_init, "mean_steps": round(float(np.mean(lengths)), 1)}
    return {
        "noise": noise,
        "init_states": n_init,
        "min_success": min(r["success"] for r in rows.values()),
        "mean_success": round(float(np.mean([r["success"] for r in rows.values()])), 4),
        "per_task": rows,
    }


def dataset_write(taskset, episodes_per_task: int) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="capfloor_bench_"))
    try:
        started, cpu_started = time.perf_counter(), time.process_time()
        summary = record_demos(taskset, tmp / "demos", episodes_per_task=episodes_per_task, progress=False)
        wall = time.perf_counter() - started
        cpu = time.process_time() - cpu_started
        size = sum(f.stat().st_size for f in (tmp / "demos").rglob("*") if f.is_file())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "episodes_per_task": episodes_per_task,
        "episodes": summary.episodes,
        "frames": summary.frames,
        "attempts": summary.attempts,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "ms_per_frame": round(1e3 * wall / summary.frames, 2),
        "size_mb": round(size / 2**20, 1),
    }


def main() -> None:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument("--steps", type=int, default=4000, help="env steps for the speed measurement")
    parser.add_argument("--init-states", type=int, default=50, help="eval init states per task")
    parser.add_argument("--episodes-per-task", type=int, default=DEFAULT_EPISODES_PER_TASK)
    parser.add_argument("--skip-write", action="store_true", help="skip the dataset write")
    args = parser.parse_args()
    taskset = get_taskset("tabletop")
    out: dict = {"load_before": _load(), "mujoco_gl": os.environ.get("MUJOCO_GL")}
    out["env"] = env_speed(taskset, args.steps)
    out["mujoco_gl"] = os.environ.get("MUJOCO_GL")
    out["expert"] = expert_table(taskset, 0.0, args.init_states)
    out["expert_demo_noise"] = expert_table(taskset, DEFAULT_NOISE, args.init_states)
    if not args.skip_write:
        out["dataset"] = dataset_write(taskset, args.episodes_per_task)
    out["load_after"] = _load()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
