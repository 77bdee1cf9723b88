"""Closed-loop evaluation: roll a checkpoint out on a task set's simulator, in parallel workers.

Episode ``i`` of every task starts from the task's init state ``i`` (the paper: 50 per task). Each
step the execution strategy (temporal ensembling by default, replanning every step) turns the
policy's chunks into one action; the episode ends on success or at the task's ``max_steps``.

Workers are ``spawn``-ed processes, each with one torch thread, its own copy of the policy and one
simulator per task it has seen; an :class:`Evaluator` keeps them alive across :meth:`Evaluator.run`
calls, so a sequential test can ask for batch after batch of rollouts without restarting anything.

Example::

    with Evaluator("runs/t0/checkpoint", "tabletop", workers=2) as ev:
        first = ev.run(range(0, 10))
        more = ev.run(range(10, 20))
    result = first.merge(more)
    print(result.overall, result.per_suite())

``checkpoint="expert"`` rolls out the task set's scripted expert (``make_expert``) instead, which
measures the simulator and the demos' ceiling.

Task ids: the policy's task-embedding row of each task is looked up by instruction in the checkpoint's
task map (:func:`policy_task_ids`), not taken from the task's position. So a pooled 40-task ``libero``
checkpoint runs on one 10-task suite or a LIBERO-PRO suite (whose tasks keep the base instruction), a
``libero_90`` checkpoint gets the shared id of tasks with the same instruction, and a task the
checkpoint was trained without demos of (``tasks_present`` in its extra) is left out and named in
:attr:`EvalResult.left_out`. :class:`EvalOptions` holds the strategy, its knobs and the permutation
probe (``permute_tasks``), which rewrites that mapping at evaluation only.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from capfloor.errors import CapfloorError
from capfloor.eval_options import PERMUTATIONS, EvalOptions, permute_task_ids, policy_task_ids
from capfloor.stats import wilson_interval

__all__ = [
    "Episode",
    "EvalOptions",
    "EvalResult",
    "Evaluator",
    "evaluate",
    "policy_task_ids",
    "permute_task_ids",
    "wilson_interval",
    "EXPERT",
    "DEFAULT_EPISODES",
    "PERMUTATIONS",
]

EXPERT = "expert"
DEFAULT_EPISODES = 50  # the paper: 50 episodes per task


@dataclass(frozen=True)
class Episode:
    """One rollout: which task and init state, whether it succeeded, and how many steps it ran.

    ``task_id`` is the task's index in the task set's ``tasks`` (what :meth:`Evaluator.run` takes); it is
    the policy's embedding row too, except where tasks share an instruction (``libero_90``) or the
    checkpoint was trained on another task set (see :func:`policy_task_ids`).
    """

    task_id: int
    suite: str
    init_index: int
    success: bool
    length: int


def _summary(k: int, n: int, lengths: list[int]) -> dict[str, Any]:
    lo, hi = wilson_interval(k, n)
    return {
        "successes": k,
        "n": n,
        "success": k / n if n else 0.0,
        "ci95": [lo, hi],
        "mean_length": sum(lengths) / len(lengths) if lengths else 0.0,
    }


@dataclass
class EvalResult:
    """Rollout outcomes and their summaries.

    Attributes:
        taskset: task set name.
        checkpoint: the evaluated checkpoint (or ``"expert"``).
        strategy: execution strategy.
        episodes: every rollout, sorted by (task_id, init_index).
        task_names: ``{task_id: name}`` of the evaluated tasks.
        wall_s: wall-clock seconds the rollouts took (summed over merged results).
        options: the :class:`EvalOptions` the rollouts ran with (``EvalOptions.to_dict``).
        left_out: ``{task name: why}`` of the task set's tasks that were not evaluated (no demos).
    """

    taskset: str
    checkpoint: str
    strategy: str
    episodes: list[Episode] = field(default_factory=list)
    task_names: dict[int, str] = field(default_factory=dict)
    wall_s: float = 0.0
    options: dict[str, Any] = field(default_factory=dict)
    left_out: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.episodes = sorted(self.episodes, key=lambda e: (e.task_id, e.init_index))

    @property
    def n_rollouts(self) -> int:
        return len(self.episodes)

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    def per_task(self) -> dict[int, dict[str, Any]]:
        """``{task_id: {suite, name, successes, n, success, ci95, mean_length}}``."""
        out: dict[int, dict[str, Any]] = {}
        for task_id in sorted({e.task_id for e in self.episodes}):
            eps = [e for e in self.episodes if e.task_id == task_id]
            out[task_id] = {
                "suite": eps[0].suite,
                "name": self.task_names.get(task_id, str(task_id)),
                **_summary(sum(e.success for e in eps), len(eps), [e.length for e in eps]),
            }
        return out

    def per_suite(self) -> dict[str, dict[str, Any]]:
        """``{suite: {successes, n, success, ci95, mean_length, tasks}}`` (suites in task-id order)."""
        out: dict[str, dict[str, Any]] = {}
        for suite in dict.fromkeys(e.suite for e in self.episodes):
            eps = [e for e in self.episodes if e.suite == suite]
            out[suite] = {
                **_summary(sum(e.success for e in eps), len(eps), [e.length for e in eps]),
                "tasks": len({e.task_id for e in eps}),
            }
        return out

    @property
    def overall(self) -> float:
        """Mean of the suites' success rates (the paper's headline number)."""
        suites = self.per_suite()
        return sum(s["success"] for s in suites.values()) / len(suites) if suites else 0.0

    @property
    def interval(self) -> tuple[float, float]:
        """Wilson 95% interval of the pooled success rate (equals :attr:`overall` for equal suite sizes)."""
        return wilson_interval(self.successes, self.n_rollouts)

    def merge(self, other: EvalResult) -> EvalResult:
        """Both results' rollouts together; the same (task, init state) twice is an error."""
        if (other.taskset, other.checkpoint, other.strategy, other.options) != (
            self.taskset,
            self.checkpoint,
            self.strategy,
            self.options,
        ):
            raise CapfloorError(
                "cannot merge evaluations of different checkpoints, task sets or strategies "
                "(merge results of one Evaluator)"
            )
        seen = {(e.task_id, e.init_index) for e in self.episodes}
        dup = [(e.task_id, e.init_index) for e in other.episodes if (e.task_id, e.init_index) in seen]
        if dup:
            raise CapfloorError(
                f"both results contain rollout (task, init) {dup[0]} (evaluate disjoint init ranges)"
            )
        return EvalResult(
            self.taskset,
            self.checkpoint,
            self.strategy,
            self.episodes + other.episodes,
            {**self.task_names, **other.task_names},
            self.wall_s + other.wall_s,
            dict(self.options),
            {**self.left_out, **other.left_out},
        )

    def to_json(self) -> dict[str, Any]:
        lo, hi = self.interval
        return {
            "taskset": self.taskset,
            "checkpoint": self.checkpoint,
            "strategy": self.strategy,
            "options": self.options,
            "left_out": self.left_out,
            "overall": self.overall,
            "ci95": [lo, hi],
            "n_rollouts": self.n_rollouts,
            "successes": self.successes,
            "wall_s": self.wall_s,
            "per_suite": self.per_suite(),
            "per_task": {str(k): v for k, v in self.per_task().items()},
            "task_names": {str(k): v for k, v in self.task_names.items()},
            "episodes": [asdict(e) for e in self.episodes],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any] | str | Path) -> EvalResult:
        if isinstance(data, (str, Path)):
            data = json.loads(Path(data).read_text())
        return cls(
            taskset=data["taskset"],
            checkpoint=data["checkpoint"],
            strategy=data["strategy"],
            episodes=[Episode(**e) for e in data["episodes"]],
            task_names={int(k): v for k, v in data.get("task_names", {}).items()},
            wall_s=float(data.get("wall_s", 0.0)),
            options=dict(data.get("options") or {}),
            left_out=dict(data.get("left_out") or {}),
        )

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        return path


# --- worker side ---------------------------------------------------------------------------------


def max_live_envs(taskset) -> int | None:
    """How many envs one eval worker keeps alive (None: one per task, never closed).

    A task set whose envs are heavy says so with a ``max_live_envs`` attribute: a worker that kept all
    ten LIBERO-Object camera envs peaked at 9.4 GB, so all 40 of ``libero`` would not fit in 24 GB.
    """
    limit = getattr(taskset, "max_live_envs", None)
    return None if limit is None else max(int(limit), 1)


_WORKER: dict[str, Any] = {}


def _worker_init(
    checkpoint: str,
    taskset_name: str,
    strategy: str,
    video_dir: str | None,
    policy_ids: list[int] | None = None,
    executor_kwargs: dict[str, Any] | None = None,
    onnx_dir: str | None = None,
) -> None:
    """Runs once in each spawned worker: one torch thread, load the policy and the task set
    (``onnx_dir``: run the checkpoint's ONNX export there with ONNX Runtime, one thread).

    ``policy_ids[i]`` is the embedding row task ``i`` runs with (default: ``tasks[i].task_id``).
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from capfloor.tasksets import get_taskset

    _WORKER.clear()
    _WORKER["taskset"] = get_taskset(taskset_name)
    _WORKER["envs"] = {}
    _WORKER["strategy"] = strategy
    _WORKER["policy_ids"] = list(policy_ids) if policy_ids is not None else None
    _WORKER["executor_kwargs"] = dict(executor_kwargs or {})
    _WORKER["video_dir"] = Path(video_dir) if video_dir else None
    if checkpoint == EXPERT:
        _WORKER["policy"] = None
        _WORKER["data_resolution"] = None
    else:
        from minerva_models import load_checkpoint

        policy, info = load_checkpoint(checkpoint)
        policy.eval()
        if onnx_dir is not None:
            from minerva_models.onnx_policy import OnnxPolicy

            policy = OnnxPolicy(onnx_dir, threads=1)
        _WORKER["policy"] = policy
        _WORKER["data_resolution"] = (info.extra or {}).get("data_resolution")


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


def _run_episode(job: tuple[int, int]) -> Episode:
    """Roll out task ``job[0]`` from init state ``job[1]`` in this worker."""
    import numpy as np
    import torch

    from capfloor.tasksets.base import image_key

    task_id, init_index = job
    w = _WORKER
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


# --- main side -----------------------------------------------------------------------------------


def _check_checkpoint(
    checkpoint: str, taskset, options: EvalOptions
) -> tuple[list[int | None], dict[str, str]]:
    """The checkpoint must exist and fit the task set; returns :func:`policy_task_ids` (probe applied)."""
    path = Path(checkpoint)
    if not (path / "config.json").is_file():
        raise CapfloorError(
            f"checkpoint {checkpoint!r} not found (pass a checkpoint dir written by `capfloor train`)"
        )
    from minerva_models import MinervaError, load_checkpoint, make_executor

    policy, info = load_checkpoint(path)
    cfg = policy.config
    problems = []
    if tuple(cfg.views) != tuple(taskset.views):
        problems.append(f"views {list(cfg.views)} vs {list(taskset.views)}")
    if (cfg.state_dim, cfg.action_dim) != (taskset.state_dim, taskset.action_dim):
        problems.append(
            f"state/action dims {cfg.state_dim}/{cfg.action_dim} vs {taskset.state_dim}/{taskset.action_dim}"
        )
    task_map = {int(k): v for k, v in (info.task_map or {}).items()}
    if not task_map:
        n_ids = getattr(taskset, "n_task_ids", None) or len(taskset.tasks)
        if cfg.n_tasks != n_ids:
            problems.append(f"{cfg.n_tasks} task ids vs {n_ids} in the task set (and no task map)")
    if problems:
        raise CapfloorError(
            f"checkpoint {checkpoint} does not match task set {taskset.name!r}: {'; '.join(problems)} "
            "(evaluate on the task set it was trained on)"
        )
    ids, left_out = policy_task_ids(taskset, cfg.n_tasks, task_map, (info.extra or {}).get("tasks_present"))
    if options.permute_tasks is not None:
        ids = permute_task_ids(ids, [t.suite for t in taskset.tasks], options.permute_tasks)
    try:  # the knobs' values are checked by the executor itself, once, here
        make_executor(options.strategy, policy, **options.executor_kwargs())
    except MinervaError as exc:
        raise CapfloorError(str(exc)) from None
    return ids, left_out


class Evaluator:
    """A pool of simulator workers for one checkpoint and task set; use as a context manager.

    Args:
        checkpoint: a minerva_models checkpoint dir, or ``"expert"`` for the task set's scripted expert.
        taskset: task set name (or ``module:factory``); workers resolve it by name.
        workers: simulator processes (each one torch thread).
        strategy: execution strategy name (``minerva_models.EXECUTORS``), when ``options`` is not given.
        video_dir: if set, every rollout is written there as an mp4 (views side by side).
        progress: show a rich progress bar.
        options: the strategy, its knobs and the permutation probe (:class:`EvalOptions`).
        runtime: ``torch``, or ``onnx``: the checkpoint is exported to ONNX once (into a temporary
            directory removed at :meth:`close`) and every worker runs it with ONNX Runtime.
    """

    def __init__(
        self,
        checkpoint: str | Path,
        taskset: str,
        workers: int = 1,
        strategy: str = "temporal_ensembling",
        video_dir: str | Path | None = None,
        progress: bool = True,
        options: EvalOptions | None = None,
        runtime: str = "torch",
    ):
        from capfloor.tasksets import get_taskset

        if runtime not in ("torch", "onnx"):
            raise CapfloorError(f"unknown runtime {runtime!r} (choose torch or onnx)")
        self._onnx_tmp: str | None = None

        if not isinstance(workers, int) or workers < 1:
            raise CapfloorError(f"workers={workers!r} must be an integer >= 1")
        self.taskset_name = taskset
        self.taskset = get_taskset(taskset)
        self.checkpoint = str(checkpoint)
        self.options = options if options is not None else EvalOptions(strategy=strategy)
        self.strategy = self.options.strategy if self.checkpoint != EXPERT else EXPERT
        self.workers = workers
        self.progress = progress
        self.policy_ids: list[int | None] | None = None
        self.left_out: dict[str, str] = {}
        if self.checkpoint == EXPERT:
            if not callable(getattr(self.taskset, "make_expert", None)):
                raise CapfloorError(
                    f"task set {self.taskset.name!r} has no scripted expert (evaluate a checkpoint)"
                )
        else:
            self.policy_ids, self.left_out = _check_checkpoint(self.checkpoint, self.taskset, self.options)
        ok, why = self.taskset.available()
        if not ok:
            raise CapfloorError(f"task set {self.taskset.name!r} cannot run here: {why}")
        onnx_dir = None
        if runtime == "onnx" and self.checkpoint != EXPERT:
            import tempfile

            from capfloor.export import export_onnx

            self._onnx_tmp = tempfile.mkdtemp(prefix="capfloor-eval-onnx-")
            onnx_dir = str(export_onnx(Path(self.checkpoint), Path(self._onnx_tmp) / "onnx"))
        import multiprocessing

        self._pool = multiprocessing.get_context("spawn").Pool(
            workers,
            initializer=_worker_init,
            initargs=(
                self.checkpoint,
                taskset,
                self.options.strategy,
                str(video_dir) if video_dir else None,
                self.policy_ids,
                self.options.executor_kwargs(),
                onnx_dir,
            ),
        )

    def run(self, init_indices: Sequence[int], tasks: Sequence[int] | None = None) -> EvalResult:
        """Roll out every task in ``tasks`` (indices into the task set's ``tasks``; default: all but the
        left-out ones) from each init state in ``init_indices``.

        Rollouts are handed to workers one at a time as they free up, so long and short tasks balance.
        """
        if self._pool is None:
            raise CapfloorError("this Evaluator is closed (create a new one)")
        n_tasks = len(self.taskset.tasks)
        task_ids = list(range(n_tasks)) if tasks is None else [int(t) for t in tasks]
        bad = [t for t in task_ids if not 0 <= t < n_tasks]
        if bad:
            raise CapfloorError(
                f"task ids {bad} out of range (task set {self.taskset.name!r} has {n_tasks} tasks)"
            )
        if self.policy_ids is not None:
            task_ids = [t for t in task_ids if self.policy_ids[t] is not None]
        inits = [int(i) for i in init_indices]
        limit = self.taskset.n_init_states
        if any(not 0 <= i < limit for i in inits):
            raise CapfloorError(
                f"init states must lie in 0..{limit - 1} ({self.taskset.name!r} has {limit} per task)"
            )
        # Longest tasks first, so the pool does not end waiting on one long rollout; where a worker may
        # keep only a few envs alive, one task's rollouts run back to back.
        by_task = max_live_envs(self.taskset) is not None

        def order(job: tuple[int, int]) -> tuple[int, int, int]:
            task, init = job
            first, second = (task, init) if by_task else (init, task)
            return -self.taskset.tasks[task].max_steps, first, second

        jobs = sorted(((t, i) for i in inits for t in task_ids), key=order)
        start = time.perf_counter()
        episodes: list[Episode] = []
        from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeRemainingColumn

        from capfloor.progress import Progress

        with Progress(
            TextColumn("[bold]eval"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("success {task.fields[rate]}"),
            TimeRemainingColumn(),
            disable=not self.progress,
        ) as bar:
            job = bar.add_task("eval", total=len(jobs), rate="-")
            for episode in self._pool.imap_unordered(_run_episode, jobs, chunksize=1):
                episodes.append(episode)
                rate = sum(e.success for e in episodes) / len(episodes)
                bar.update(job, advance=1, rate=f"{rate:.1%}")
        names = {t: self.taskset.tasks[t].name for t in task_ids}
        options = self.options.to_dict() if self.checkpoint != EXPERT else {}
        return EvalResult(
            self.taskset.name,
            self.checkpoint,
            self.strategy,
            episodes,
            names,
            time.perf_counter() - start,
            options,
            dict(self.left_out),
        )

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool.join()
            self._pool = None
        if getattr(self, "_onnx_tmp", None):
            import shutil

            shutil.rmtree(self._onnx_tmp, ignore_errors=True)
            self._onnx_tmp = None

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None and self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_pool", None) is not None:
            self._pool.terminate()


def evaluate(
    checkpoint: str | Path,
    taskset: str,
    episodes: int = DEFAULT_EPISODES,
    workers: int = 1,
    strategy: str = "temporal_ensembling",
    tasks: Sequence[int] | None = None,
    video_dir: str | Path | None = None,
    progress: bool = True,
    options: EvalOptions | None = None,
    runtime: str = "torch",
) -> EvalResult:
    """``episodes`` rollouts per task (init states ``0..episodes-1``) with a fresh worker pool."""
    if not isinstance(episodes, int) or episodes < 1:
        raise CapfloorError(f"episodes={episodes!r} must be an integer >= 1")
    with Evaluator(checkpoint, taskset, workers, strategy, video_dir, progress, options, runtime) as ev:
        return ev.run(range(episodes), tasks)
