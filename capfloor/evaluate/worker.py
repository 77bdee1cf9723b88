"""The eval worker process: one simulator per task it has seen, one rollout at a time.

:class:`capfloor.evaluate.Evaluator` starts each worker with :func:`worker_init` (one torch thread, the
policy or its ONNX export, the task set) and hands it rollouts through :func:`run_episode`, which
turns the policy's chunks into actions with the execution strategy, steps the env until success or the
task's ``max_steps``, and optionally writes the rollout as an mp4. :data:`WORKER` is the worker's state.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.evaluate.result import Episode

__all__ = ["EXPERT", "WORKER", "max_live_envs", "run_episode", "worker_init"]

EXPERT = "expert"  # the checkpoint name that rolls out the task set's scripted expert


def max_live_envs(taskset) -> int | None:
    """How many envs one eval worker keeps alive (None: one per task, never closed).

    A task set whose envs are heavy says so with its ``max_live_envs``: a worker that kept all ten
    LIBERO-Object camera envs peaked at 9.4 GB, so all 40 of ``libero`` would not fit in 24 GB.
    """
    limit = taskset.max_live_envs
    return None if limit is None else max(int(limit), 1)


WORKER: dict[str, Any] = {}


def worker_init(
    checkpoint: str,
    taskset_name: str,
    strategy: str,
    video_dir: str | None,
    policy_ids: list[int] | None = None,
    executor_kwargs: dict[str, Any] | None = None,
    onnx_dir: str | None = None,
    setup: Callable[[dict[str, Any]], None] | None = None,
) -> None:
    """Runs once in each spawned worker: one torch thread, load the policy and the task set
    (``onnx_dir``: run the checkpoint's ONNX export there with ONNX Runtime, one thread).

    ``policy_ids[i]`` is the embedding row task ``i`` runs with (default: ``tasks[i].task_id``).
    ``setup`` (a picklable function) is called last with :data:`WORKER`, e.g. to set an option on the
    loaded policy.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from capfloor.tasksets.registry import get_taskset

    WORKER.clear()
    WORKER["taskset"] = get_taskset(taskset_name)
    WORKER["envs"] = {}
    WORKER["strategy"] = strategy
    WORKER["policy_ids"] = list(policy_ids) if policy_ids is not None else None
    WORKER["executor_kwargs"] = dict(executor_kwargs or {})
    WORKER["video_dir"] = Path(video_dir) if video_dir else None
    if checkpoint == EXPERT:
        WORKER["policy"] = None
        WORKER["data_resolution"] = None
    else:
        from minerva_models import load_checkpoint

        policy, info = load_checkpoint(checkpoint)
        policy.eval()
        if onnx_dir is not None:
            from minerva_models.onnx_policy import OnnxPolicy

            policy = OnnxPolicy(onnx_dir, threads=1)
        WORKER["policy"] = policy
        WORKER["data_resolution"] = (info.extra or {}).get("data_resolution")
    if setup is not None:
        setup(WORKER)


def _write_video(path: Path, frames: list, fps: int) -> None:
    import av
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    pad_h, pad_w = h % 2, w % 2  # yuv420p needs even sizes
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
        stream.width, stream.height, stream.pix_fmt = w + pad_w, h + pad_h, "yuv420p"
        for frame in frames:
            if pad_h or pad_w:
                frame = np.pad(frame, ((0, pad_h), (0, pad_w), (0, 0)))
            for packet in stream.encode(
                av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
            ):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def run_episode(job: tuple[int, int]) -> Episode:
    """Roll out task ``job[0]`` from init state ``job[1]`` in this worker."""
    import numpy as np
    import torch

    from capfloor.tasksets.base import image_key

    task_id, init_index = job
    w = WORKER
    taskset = w["taskset"]
    task = taskset.tasks[task_id]
    envs = w["envs"]
    env = envs.pop(task_id, None)
    if env is None:
        resolution = w["data_resolution"] or taskset.resolution
        env = (
            taskset.make_env(task) if resolution == taskset.resolution else taskset.make_env(task, resolution)
        )
    envs[task_id] = env  # most recently used last
    limit = max_live_envs(taskset)
    while limit is not None and len(envs) > limit:
        envs.pop(next(iter(envs))).close()
    obs = env.reset(init_index)
    if w["policy"] is None:
        actor = taskset.make_expert(env)
        actor.reset()
    else:
        from minerva_models import make_executor

        # Seeding per episode makes a rollout independent of which worker runs it and of what ran before.
        actor = make_executor(
            w["strategy"], w["policy"], seed=1_000_003 * task_id + init_index, **w["executor_kwargs"]
        )
        ids = w["policy_ids"]
        actor.reset(task.task_id if ids is None else ids[task_id])
    if w["policy"] is not None and w["data_resolution"]:
        h = obs[image_key(taskset.views[0])].shape[0]
        if h != w["data_resolution"]:
            raise CapfloorError(
                f"checkpoint was trained on {w['data_resolution']} px images, task set {taskset.name!r} "
                f"renders {h} px (evaluate on the task set it was trained for)"
            )
    frames = [] if w["video_dir"] is not None else None
    success, length = False, 0
    with torch.inference_mode():
        for _ in range(task.max_steps):
            if frames is not None:
                frames.append(np.concatenate([obs[image_key(v)] for v in taskset.views], axis=1))
            action = np.asarray(actor.act(obs), dtype=np.float32)
            obs, success, done = env.step(action)
            length += 1
            if success or done:
                break
    if frames is not None:
        frames.append(np.concatenate([obs[image_key(v)] for v in taskset.views], axis=1))
        name = f"{task_id:03d}_{task.name}_init{init_index:03d}_{'success' if success else 'fail'}.mp4"
        _write_video(w["video_dir"] / name, frames, taskset.fps)
    return Episode(task_id, task.suite, init_index, bool(success), length)
