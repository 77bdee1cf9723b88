"""The scripted LIBERO expert: success per task and the cost of a kept demo; prints one JSON object.

- ``per_task``: for each task, successes of the expert (no action noise unless ``--noise``) over
  ``--episodes`` episodes in the cameras-off env, from the evaluation init states (``--init eval``,
  episode i = init state i) or from fresh bddl placements (``--init demo``, demo init state i), with
  the mean episode length and physics seconds per episode.
- ``demo`` (with ``--demos K``): the fast demo path on the first chosen task at ``--resolution`` px,
  ``K`` kept demos with ``--demo-noise``: seconds per kept demo (failed rollouts included, env creation
  excluded and reported as ``setup_s``) split into the cameras-off rollout, the re-render of the kept
  episodes and the video encoding by :class:`capfloor.demos.LeRobotWriter`.

The machine may be shared: ``load_before`` / ``load_after`` are the 1-minute load averages.

    .venv/bin/python benchmarks/libero_expert.py --tasks libero_object --episodes 5 --demos 2
    .venv/bin/python benchmarks/libero_expert.py --tasks libero_spatial --task 2 3 --episodes 50 --init demo
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _success_rates(ts, tasks, episodes: int, init: str, noise: float) -> dict:
    from capfloor.common.errors import CapfloorError
    from capfloor.tasksets.libero.expert.expert import LiberoExpert

    out = {}
    for task in tasks:
        env = ts.make_env(task, cameras=False)
        expert = LiberoExpert(env, noise=noise, seed=task.task_id)
        successes, lengths, seconds, failed = 0, [], [], []
        try:
            for i in range(episodes):
                t = time.perf_counter()
                env.reset(i) if init == "eval" else env.reset_demo(i)
                try:
                    expert.reset()
                except CapfloorError as err:  # a goal predicate the expert cannot do
                    out[task.name] = {"unsupported": str(err)}
                    break
                success, done, steps = False, False, 0
                while not done:
                    _, success, done = env.step(expert.act())
                    steps += 1
                seconds.append(time.perf_counter() - t)
                successes += int(success)
                lengths.append(steps)
                if not success:
                    failed.append(i)
        finally:
            env.close()
        if task.name in out:
            print(task.name, "unsupported", file=sys.stderr, flush=True)
            continue
        print(task.name, f"{successes}/{episodes}", "failed inits", failed, file=sys.stderr, flush=True)
        out[task.name] = {
            "episodes": episodes,
            "successes": successes,
            "success_rate": round(successes / episodes, 3),
            "failed_inits": failed,
            "mean_steps": round(float(np.mean(lengths)), 1),
            "episode_s": round(float(np.mean(seconds)), 2),
        }
    return out


def _demo_cost(ts, task, kept_wanted: int, resolution: int, noise: float) -> dict:
    from capfloor.demos import LeRobotWriter, demo_features

    t = time.perf_counter()
    source = ts.make_demo_source(task, resolution=resolution, noise=noise, seed=task.task_id)
    features = demo_features(ts.views, resolution, ts.state_dim, ts.action_dim, ts.feature_names)
    rollout_s = render_s = write_s = 0.0
    kept = attempts = frames = 0
    with tempfile.TemporaryDirectory() as tmp:
        writer = LeRobotWriter(Path(tmp) / "demos", ts.fps, features)
        _ = source.camera.raw_env, source.physics.raw_env  # build both scenes before timing episodes
        setup_s = time.perf_counter() - t
        while kept < kept_wanted and attempts < 3 * kept_wanted:
            t = time.perf_counter()
            recording = source.rollout(attempts)
            rollout_s += time.perf_counter() - t
            attempts += 1
            if not recording.success:
                continue
            t = time.perf_counter()
            episode = source.render(recording)
            render_s += time.perf_counter() - t
            t = time.perf_counter()
            writer.add_episode(episode, task.instruction)
            write_s += time.perf_counter() - t
            kept += 1
            frames += len(episode)
        t = time.perf_counter()
        writer.finalize()
        write_s += time.perf_counter() - t
    source.close()
    per = max(kept, 1)
    return {
        "task": task.name,
        "resolution": resolution,
        "noise": noise,
        "kept": kept,
        "attempts": attempts,
        "frames_per_demo": round(frames / per, 1),
        "seconds_per_kept_demo": round((rollout_s + render_s + write_s) / per, 2),
        "rollout_s_per_demo": round(rollout_s / per, 2),
        "render_s_per_demo": round(render_s / per, 2),
        "write_s_per_demo": round(write_s / per, 2),
        "render_s_per_frame": round(render_s / max(frames, 1), 4),
        "setup_s": round(setup_s, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tasks",
        default="libero_object",
        help="a LIBERO suite (libero_object, libero_spatial, libero_goal, libero_10)",
    )
    parser.add_argument("--task", type=int, nargs="*", default=None, help="task indices (default: all)")
    parser.add_argument("--episodes", type=int, default=5, help="episodes per task for the success rate")
    parser.add_argument("--init", choices=("eval", "demo"), default="eval")
    parser.add_argument("--noise", type=float, default=0.0, help="action noise while measuring success")
    parser.add_argument("--demos", type=int, default=0, help="kept demos to time (0: skip)")
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--demo-noise", type=float, default=0.1)
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    from capfloor.tasksets import get_taskset

    ts = get_taskset(args.tasks)
    tasks = ts.tasks if args.task is None else [ts.tasks[i] for i in args.task]
    load_before = os.getloadavg()[0]
    result: dict = {"tasks": args.tasks, "init": args.init, "noise": args.noise}
    if args.episodes > 0:
        result["per_task"] = _success_rates(ts, tasks, args.episodes, args.init, args.noise)
        solved = [r for r in result["per_task"].values() if "successes" in r]
        total = sum(r["successes"] for r in solved)
        result["successes"] = f"{total}/{args.episodes * len(solved)}"
        result["unsupported_tasks"] = len(tasks) - len(solved)
    if args.demos > 0:
        result["demo"] = _demo_cost(ts, tasks[0], args.demos, args.resolution, args.demo_noise)
    result["cpus"] = os.cpu_count()
    result["load_before"] = round(load_before, 2)
    result["load_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
