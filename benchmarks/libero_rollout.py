"""Where a closed-loop LIBERO rollout spends its time, per camera resolution and headless renderer.

The loop is the one ``capfloor.evaluate.worker.run_episode`` runs in each eval worker (one torch
thread): ``env = taskset.make_env(task, resolution)``, ``obs = env.reset(0)``, a temporal-ensembling
executor over a MINERVA policy built by capfloor's own code (``--preset`` with random weights,
``capfloor.configs.train.default_image_sizes`` of the resolution, ``model_config_for`` the task set),
then ``action = executor.act(obs)``, ``obs, success, done = env.step(action)``. Each renderer
(``MUJOCO_GL`` and ``PYOPENGL_PLATFORM``, both read when mujoco is imported) runs in its own child
process; the parent prints one JSON object.

Per renderer and resolution (``results[renderer][resolution]``):

- ``env_steps_per_s``: control steps per second of the closed loop (``env.step`` + ``act``), over
  ``--steps`` steps spread evenly over the first ``--tasks`` tasks of ``--suite``.
- ``per_step_s``: seconds per control step, split into parts that add up to ``total``:

  - ``render``: robosuite's ``MjSim.render``, both cameras drawn and read back;
  - ``physics``: ``MjSim.step`` + ``MjSim.forward``, MuJoCo's own C time for the
    ``sim_steps_per_step`` sim steps of one 20 Hz control step;
  - ``sim_python``: the rest of LIBERO's ``ControlEnv.step`` (the OSC controller, robosuite's
    observables, the BDDL success check);
  - ``capfloor_obs``: ``LiberoEnv._observation`` (the 180-degree flip copies, the 8-D state);
  - ``env_other``: the rest of ``LiberoEnv.step`` (the action's checks and clip);
  - ``policy_preprocess``: the policy's ``preprocess_images`` (the resize to the config's
    ``image_size``, the centre crop, the /255);
  - ``policy``: the rest of ``executor.act`` (encoder, head, ensembling, tensor conversions).

  ``shares`` are the same parts as fractions of ``total``; ``renders_per_step`` counts camera renders.
- ``reset_s``: seconds per ``env.reset(0)`` (robosuite's hard reset rebuilds the scene, then LIBERO's
  init state and the ten settle steps), split into ``render_context`` (a new MuJoCo render context,
  the scene's textures uploaded again), ``render`` (cameras drawn during the reset and settle steps),
  ``physics`` and ``rest`` (model compile, placement, controller; the remainder); ``renders`` counts
  the camera renders of one reset. ``make_env_s``: the first construction of the robosuite env,
  before any reset.
- ``transfer``: what crosses a process boundary. The evaluator sends a ``(task, init)`` job to a
  spawned worker and gets one ``Episode`` back per rollout; nothing crosses per step. ``rollout_hop_s``
  is that round trip (a real spawn pool, ``imap_unordered`` with chunksize 1, the worker doing
  nothing else), ``per_step_s`` the same spread over a full-length episode (``max_steps``), and
  ``frame_hop_s`` what one step would cost if the observation went to another process and the action
  came back (``pool.apply`` of an obs dict at this resolution), for comparison.

``frames``: for each resolution, how the renderers' frames of the reset observations (the same sim
states in both) differ: ``max_abs`` and ``mean_abs`` of the uint8 difference and ``differing``, the
fraction of pixel values that differ. ``load_before`` / ``load_after`` are 1-minute load averages; on
a shared machine compare shares, not absolute times.

    nice -n 19 env OMP_NUM_THREADS=1 .venv/bin/python benchmarks/libero_rollout.py \\
        --resolutions 64,128 --renderer egl,osmesa --suite libero_object --tasks 10 --steps 2000
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RENDERERS = {"egl": "egl", "osmesa": "osmesa"}  # MUJOCO_GL -> PYOPENGL_PLATFORM
STEP_PARTS = (
    "render",
    "physics",
    "sim_python",
    "capfloor_obs",
    "env_other",
    "policy_preprocess",
    "policy",
)


class Clock:
    """Seconds spent in wrapped functions, summed per bucket while a phase is active.

    A wrapped call inside another wrapped call counts in both buckets; the parent's own share is
    computed by subtraction.
    """

    def __init__(self):
        self.spent: dict[str, float] = {}
        self.active = False
        self.counted: set[str] = set()  # buckets whose calls are counted too, as "<bucket>_calls"

    @contextlib.contextmanager
    def phase(self):
        self.spent = {}
        self.active = True
        try:
            yield self.spent
        finally:
            self.active = False

    def wrap(self, owner, name: str, bucket: str) -> None:
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            if not self.active:
                return original(*args, **kwargs)
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.spent[bucket] = self.spent.get(bucket, 0.0) + time.perf_counter() - start
                if bucket in self.counted:
                    self.spent[f"{bucket}_calls"] = self.spent.get(f"{bucket}_calls", 0) + 1

        setattr(owner, name, timed)


def _instrument(clock: Clock) -> None:
    """Time the simulator's and the policy's hot calls in this process.

    Class attributes are wrapped (robosuite rebuilds its ``MjSim`` at every hard reset, so instance
    patches would not survive one); only this benchmark's child process is affected.
    """
    from robosuite.utils import binding_utils

    import minerva_models.policy as minerva_policy
    from capfloor.tasksets.libero.env import LiberoEnv
    from capfloor.tasksets.libero.sim import control_env_class

    clock.wrap(control_env_class(), "step", "sim_step")
    clock.wrap(binding_utils.MjSim, "render", "render")
    clock.wrap(binding_utils.MjSim, "step", "physics_step")
    clock.wrap(binding_utils.MjSim, "forward", "physics_forward")
    clock.counted.update({"physics_step", "render"})
    clock.wrap(binding_utils.MjRenderContextOffscreen, "__init__", "render_context")
    clock.wrap(LiberoEnv, "_observation", "capfloor_obs")
    clock.wrap(minerva_policy, "preprocess_images", "policy_preprocess")


def _policy(taskset, preset: str, resolution: int):
    """A random-weight ``preset`` built as capfloor builds a student for frames of ``resolution`` px."""
    import torch

    from capfloor.configs.train import default_image_sizes, model_config_for
    from minerva_models import MinervaPolicy, get_preset

    torch.set_num_threads(1)
    image_size, crop_size = default_image_sizes(resolution)
    cfg = model_config_for(taskset, get_preset(preset, image_size=image_size, crop_size=crop_size))
    return MinervaPolicy(cfg, seed=0).eval()


def _echo_episode(job: tuple[int, int]):
    from capfloor.evaluate.result import Episode

    return Episode(job[0], "suite", job[1], False, 280)


def _echo_action(obs: dict) -> np.ndarray:
    return np.zeros(7, dtype=np.float32)


def _transfer(obs: dict, max_steps: int, repeats: int = 50) -> dict[str, float]:
    """The evaluator's per-rollout hop, and a per-step obs/action hop for comparison (spawn pool)."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(1) as pool:
        pool.apply(_echo_action, (obs,))  # the worker is up and has imported what it needs
        list(pool.imap_unordered(_echo_episode, [(0, 0)], chunksize=1))
        start = time.perf_counter()
        list(pool.imap_unordered(_echo_episode, [(t, 0) for t in range(repeats)], chunksize=1))
        rollout_hop = (time.perf_counter() - start) / repeats
        start = time.perf_counter()
        for _ in range(repeats):
            pool.apply(_echo_action, (obs,))
        frame_hop = (time.perf_counter() - start) / repeats
    return {
        "rollout_hop_s": rollout_hop,
        "per_step_s": rollout_hop / max_steps,
        "frame_hop_s": frame_hop,
    }


def _rollout_task(env, policy, task, steps: int, clock: Clock, totals: dict) -> dict[str, np.ndarray]:
    """Reset ``env`` to init 0 and run ``steps`` closed-loop steps; adds the times to ``totals``."""
    import torch

    from minerva_models import make_executor

    with clock.phase() as spent:
        start = time.perf_counter()
        obs = env.reset(0)
        spent["total"] = time.perf_counter() - start
    totals["resets"].append(dict(spent))
    first = {k: v.copy() for k, v in obs.items()}
    actor = make_executor("temporal_ensembling", policy, seed=task.task_id)
    actor.reset(task.task_id)
    step = totals["step"]
    with torch.inference_mode():
        for _ in range(steps):
            with clock.phase() as spent:
                start = time.perf_counter()
                action = np.asarray(actor.act(obs), dtype=np.float32)
                mid = time.perf_counter()
                obs, success, done = env.step(action)
                end = time.perf_counter()
            spent["act"], spent["env_step"] = mid - start, end - mid
            for key, value in spent.items():
                step[key] = step.get(key, 0.0) + value
            step["n"] = step.get("n", 0) + 1
            if done:
                obs = env.reset(0)  # rare at these step counts; not timed as a step
                actor.reset(task.task_id)
    return first


def _step_parts(step: dict) -> dict[str, float]:
    """Per-step seconds of each part of :data:`STEP_PARTS`; they add up to ``total``."""
    n = step["n"]
    sec = {k: v / n for k, v in step.items() if k != "n"}
    get = sec.get
    parts = {
        "render": get("render", 0.0),
        "physics": get("physics_step", 0.0) + get("physics_forward", 0.0),
        "capfloor_obs": get("capfloor_obs", 0.0),
        "policy_preprocess": get("policy_preprocess", 0.0),
    }
    parts["sim_python"] = sec["sim_step"] - parts["render"] - parts["physics"]
    parts["env_other"] = sec["env_step"] - sec["sim_step"] - parts["capfloor_obs"]
    parts["policy"] = sec["act"] - parts["policy_preprocess"]
    parts["total"] = sec["env_step"] + sec["act"]
    return {k: parts[k] for k in (*STEP_PARTS, "total")}


def _reset_parts(resets: list[dict]) -> dict[str, float]:
    mean = {k: float(np.mean([r.get(k, 0.0) for r in resets])) for k in ("total", "render_context", "render")}
    mean["physics"] = float(
        np.mean([r.get("physics_step", 0.0) + r.get("physics_forward", 0.0) for r in resets])
    )
    mean["rest"] = mean["total"] - mean["render_context"] - mean["render"] - mean["physics"]
    mean["renders"] = float(np.mean([r.get("render_calls", 0) for r in resets]))
    return mean


def _measure(args, resolution: int, clock: Clock, frames_out: dict) -> dict:
    """One resolution in this (renderer's) process."""
    from capfloor.tasksets.registry import get_taskset

    taskset = get_taskset(args.suite)
    tasks = taskset.tasks[: args.tasks]
    policy = _policy(taskset, args.preset, resolution)
    totals: dict = {"step": {}, "resets": []}
    make_s = []
    obs = None
    for k, task in enumerate(tasks):
        steps = args.steps // len(tasks) + (1 if k < args.steps % len(tasks) else 0)
        env = taskset.make_env(task, resolution)
        start = time.perf_counter()
        _ = env.raw_env  # the robosuite env, before any reset
        make_s.append(time.perf_counter() - start)
        obs = _rollout_task(env, policy, task, steps, clock, totals)
        for view, frame in obs.items():
            if frame.ndim == 3:
                frames_out[f"{resolution}/{task.name}/{view}"] = frame
        env.close()
    parts = _step_parts(totals["step"])
    return {
        "tasks": [t.name for t in tasks],
        "steps": totals["step"]["n"],
        "model": {
            "preset": args.preset,
            "image_size": policy.config.image_size,
            "crop_size": policy.config.crop_size,
        },
        "sim_steps_per_step": totals["step"].get("physics_step_calls", 0) / totals["step"]["n"],
        "renders_per_step": totals["step"].get("render_calls", 0) / totals["step"]["n"],
        "env_steps_per_s": 1.0 / parts["total"],
        "per_step_s": parts,
        "shares": {k: parts[k] / parts["total"] for k in STEP_PARTS},
        "reset_s": _reset_parts(totals["resets"]),
        "make_env_s": float(np.mean(make_s)),
        "transfer": _transfer(obs, tasks[0].max_steps),
    }


def _child(args) -> None:
    """Runs in a process whose ``MUJOCO_GL`` is already set: every resolution, JSON to stdout."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from capfloor.tasksets.libero.sim import import_libero

    import_libero()
    clock = Clock()
    _instrument(clock)
    frames: dict[str, np.ndarray] = {}
    out = {str(r): _measure(args, r, clock, frames) for r in args.resolutions}
    np.savez_compressed(args.frames, **frames)
    print(json.dumps(out))


def _compare_frames(paths: dict[str, Path], resolutions: list[int]) -> dict:
    """How the first two renderers' reset frames differ, per resolution."""
    if len(paths) < 2:
        return {}
    (name_a, path_a), (name_b, path_b) = list(paths.items())[:2]
    a, b = np.load(path_a), np.load(path_b)
    out = {"pair": [name_a, name_b]}
    for r in resolutions:
        keys = sorted(k for k in a.files if k.startswith(f"{r}/") and k in b.files)
        diff = np.concatenate([np.abs(a[k].astype(np.int16) - b[k].astype(np.int16)).ravel() for k in keys])
        out[str(r)] = {
            "frames": len(keys),
            "max_abs": int(diff.max()),
            "mean_abs": float(diff.mean()),
            "differing": float((diff > 0).mean()),
        }
    return out


def _rounded(x, digits: int = 5):
    if isinstance(x, dict):
        return {k: _rounded(v, digits) for k, v in x.items()}
    if isinstance(x, list):
        return [_rounded(v, digits) for v in x]
    return round(x, digits) if isinstance(x, float) else x


def _parse() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolutions", default="64,128", help="camera sides in px, comma-separated")
    parser.add_argument("--steps", type=int, default=300, help="measured control steps per configuration")
    parser.add_argument("--renderer", default="egl,osmesa", help="MUJOCO_GL values, comma-separated")
    parser.add_argument("--suite", default="libero_object", help="a LIBERO task set name")
    parser.add_argument("--tasks", type=int, default=10, help="the first N tasks of the suite")
    parser.add_argument("--preset", default="minerva-0.5m", help="minerva_models preset (random weights)")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--frames", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    args.resolutions = [int(r) for r in str(args.resolutions).split(",")]
    bad = [r for r in args.renderer.split(",") if r not in RENDERERS]
    if bad:
        parser.error(f"unknown renderer {bad[0]!r} (choose from {', '.join(RENDERERS)})")
    if args.tasks < 1 or args.steps < args.tasks:
        parser.error(f"need --tasks >= 1 and --steps >= --tasks, got {args.tasks} and {args.steps}")
    return args


def main() -> None:
    args = _parse()
    if args.child is not None:
        _child(args)
        return
    load_before = os.getloadavg()[0]
    results, frame_files = {}, {}
    with tempfile.TemporaryDirectory(prefix="libero-rollout-") as tmp:
        for renderer in args.renderer.split(","):
            frame_files[renderer] = Path(tmp) / f"{renderer}.npz"
            env = dict(os.environ, MUJOCO_GL=renderer, PYOPENGL_PLATFORM=RENDERERS[renderer])
            cmd = [sys.executable, __file__, *sys.argv[1:], "--child", renderer]
            cmd += ["--frames", str(frame_files[renderer])]
            start = time.perf_counter()
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                results[renderer] = {"error": proc.stderr.strip().splitlines()[-1:]}
                frame_files.pop(renderer)
                continue
            results[renderer] = json.loads(proc.stdout.strip().splitlines()[-1])
            results[renderer]["wall_s"] = time.perf_counter() - start
        frames = _compare_frames(frame_files, args.resolutions)
    print(
        json.dumps(
            _rounded(
                {
                    "suite": args.suite,
                    "resolutions": args.resolutions,
                    "results": results,
                    "frames": frames,
                    "cpus": os.cpu_count(),
                    "load_before": load_before,
                    "load_after": os.getloadavg()[0],
                }
            )
        )
    )


if __name__ == "__main__":
    main()
