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

This module is the main side (the worker pool, checkpoint checks, job order); a worker's rollouts are
:mod:`capfloor.evaluate.worker`, the results and their summaries :mod:`capfloor.evaluate.result`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

from capfloor.common.errors import CapfloorError
from capfloor.configs.eval import RUNTIMES, EvalOptions, permute_task_ids, policy_task_ids
from capfloor.evaluate.result import Episode, EvalResult
from capfloor.evaluate.worker import EXPERT, max_live_envs, run_episode, worker_init

__all__ = ["DEFAULT_EPISODES", "Evaluator", "evaluate"]

DEFAULT_EPISODES = 50  # the paper: 50 episodes per task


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
        n_ids = taskset.n_task_ids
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
        worker_setup: a picklable function each worker calls with its state (:data:`WORKER
            <capfloor.evaluate.worker.WORKER>`) once the policy is loaded (``benchmarks/onnx_rollouts.py``
            unfolds the policy's BatchNorms with it).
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
        worker_setup: Callable[[dict], None] | None = None,
    ):
        from capfloor.tasksets.registry import get_taskset

        if runtime not in RUNTIMES:
            raise CapfloorError(f"unknown runtime {runtime!r} (choose one of: {', '.join(RUNTIMES)})")
        self._onnx_tmp: str | None = None

        if not isinstance(workers, int) or workers < 1:
            raise CapfloorError(f"workers={workers!r} must be an integer >= 1")
        self.taskset_name = taskset
        self.taskset = get_taskset(taskset)
        self.checkpoint = str(checkpoint)
        self.options = options if options is not None else EvalOptions(strategy=strategy)
        self.strategy = self.options.strategy if self.checkpoint != EXPERT else EXPERT
        self.workers = workers
        self.runtime = runtime
        self.progress = progress
        self.policy_ids: list[int | None] | None = None
        self.left_out: dict[str, str] = {}
        if self.checkpoint == EXPERT:
            if self.taskset.make_expert is None:
                raise CapfloorError(
                    f"task set {self.taskset.name!r} has no scripted expert (evaluate a checkpoint)"
                )
        else:
            self.policy_ids, self.left_out = _check_checkpoint(self.checkpoint, self.taskset, self.options)
        ok, why = self.taskset.available()
        if not ok:
            raise CapfloorError(f"task set {self.taskset.name!r} cannot run here: {why}")
        onnx_dir = None
        if runtime != "torch" and self.checkpoint != EXPERT:
            import tempfile

            from capfloor.deploy.onnx import export_onnx
            from capfloor.deploy.quantize import export_onnx_int8

            self._onnx_tmp = tempfile.mkdtemp(prefix="capfloor-eval-onnx-")
            to_onnx = export_onnx_int8 if runtime == "onnx-int8" else export_onnx
            onnx_dir = str(to_onnx(Path(self.checkpoint), Path(self._onnx_tmp) / "onnx"))
        import multiprocessing

        self._pool = multiprocessing.get_context("spawn").Pool(
            workers,
            initializer=worker_init,
            initargs=(
                self.checkpoint,
                taskset,
                self.options.strategy,
                str(video_dir) if video_dir else None,
                self.policy_ids,
                self.options.executor_kwargs(),
                onnx_dir,
                worker_setup,
            ),
        )

    def run(
        self,
        init_indices: Sequence[int],
        tasks: Sequence[int] | None = None,
        on_rollout: Callable[[int, int, int], None] | None = None,
    ) -> EvalResult:
        """Roll out every task in ``tasks`` (indices into the task set's ``tasks``; default: all but the
        left-out ones) from each init state in ``init_indices``; ``on_rollout(done, total, successes)``
        is called as each rollout finishes (a search's progress line counts them).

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

        from capfloor.common.progress import Progress

        with Progress(
            TextColumn("[bold]eval"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("success {task.fields[rate]}"),
            TimeRemainingColumn(),
            disable=not self.progress,
        ) as bar:
            job = bar.add_task("eval", total=len(jobs), rate="-")
            successes = 0
            for episode in self._pool.imap_unordered(run_episode, jobs, chunksize=1):
                episodes.append(episode)
                successes += int(episode.success)
                bar.update(job, advance=1, rate=f"{successes / len(episodes):.1%}")
                if on_rollout is not None:
                    on_rollout(len(episodes), len(jobs), successes)
        names = {t: self.taskset.tasks[t].name for t in task_ids}
        options = self.options.to_dict() if self.checkpoint != EXPERT else {}
        if self.runtime != "torch" and self.checkpoint != EXPERT:
            options["runtime"] = self.runtime  # torch is left implicit, as results before it were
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
