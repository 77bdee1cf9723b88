"""The search's entry points: ``capfloor search`` (:func:`run_search`) and ``capfloor worker``
(:func:`run_worker`), with the local worker processes and the ``teacher: auto`` training."""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from pathlib import Path
from typing import Any

from capfloor.demos import ensure_demos
from capfloor.errors import CapfloorError
from capfloor.progress import search_bar
from capfloor.search.backends import TrainEvalBackend, make_backend
from capfloor.search.decision import FloorState
from capfloor.search.runner import Search
from capfloor.search.storage import ATTR_BACKEND, ATTR_CONFIG, check_task_list, open_storage, quiet_optuna
from capfloor.study import StudyConfig, study_from_dict

__all__ = ["run_search", "run_worker"]


def _worker_entry(
    storage_spec: str | None, study_name: str, run_dir: str, gpu: int | None = None, local_workers: int = 1
) -> None:
    os.environ["CAPFLOOR_LOCAL_WORKERS"] = str(local_workers)
    if gpu is not None:  # one worker per GPU: pin before torch initialises CUDA
        os.environ["CUDA_VISIBLE_DEVICES"] = str(gpu)
    run_worker(storage_spec, study_name, Path(run_dir))


def _cuda_count() -> int:
    try:
        import torch

        return torch.cuda.device_count()
    except ImportError:
        return 0


def _train_teacher(cfg: StudyConfig, run_dir: Path) -> StudyConfig:
    """``teacher: auto``: train the widest candidate of the space once and distil every trial from it."""
    backend = TrainEvalBackend(cfg)
    cand = backend.describe({"width": cfg.space.width[1]})
    ckpt = backend.train(cand, cfg.seed, run_dir / "teacher")
    return cfg.with_overrides(teacher=str(ckpt))


def run_worker(storage_spec: str | None, study_name: str, run_dir: Path | None = None) -> FloorState:
    """Join an existing study (``capfloor worker``): its config and backend come from the storage."""
    import optuna

    quiet_optuna()
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / study_name
    storage = open_storage(storage_spec, run_dir)
    try:
        stored = optuna.load_study(study_name=study_name, storage=storage)
    except KeyError as exc:
        raise CapfloorError(
            f"no study {study_name!r} there (start it: capfloor search --storage URL --study {study_name})"
        ) from exc
    data = stored.user_attrs.get(ATTR_CONFIG)
    if data is None:
        raise CapfloorError(
            f"study {study_name!r} was not created by capfloor search (start it with capfloor search)"
        )
    cfg = study_from_dict(data, source=f"study {study_name}")
    backend = make_backend(cfg, stored.user_attrs.get(ATTR_BACKEND, {"kind": "train_eval"}))
    search = Search(cfg, backend, run_dir, storage)
    return search.work()


def run_search(
    cfg: StudyConfig,
    run_dir: Path | None = None,
    storage: str | None = None,
    workers: int = 1,
    backend_spec: dict[str, Any] | None = None,
    progress: bool = True,
) -> FloorState:
    """``capfloor search``: create or resume the study, run ``workers`` local workers, return the floor."""
    quiet_optuna()
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / cfg.name
    backend_spec = backend_spec or {"kind": "train_eval"}
    taskset = task_names = None
    version = 1
    if backend_spec.get("kind") == "train_eval":
        from capfloor.tasksets import get_taskset
        from capfloor.tasksets.base import taskset_version

        taskset = get_taskset(cfg.tasks)  # an unknown task set fails before anything is written
        task_names = [t.name for t in taskset.tasks]
        version = taskset_version(taskset)
    run_dir.mkdir(parents=True, exist_ok=True)
    if workers > 1 and storage == ":memory:":
        raise CapfloorError(
            "--workers > 1 needs a shared storage (leave --storage out for the run-dir journal)"
        )
    store = open_storage(storage, run_dir)
    if backend_spec.get("kind") == "train_eval":
        check_task_list(store, cfg, task_names, run_dir, version)
        ensure_demos(cfg, taskset)
        if cfg.teacher == "auto":
            cfg = _train_teacher(cfg, run_dir)
    backend = make_backend(cfg, backend_spec)
    (run_dir / "study.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    with search_bar(cfg, progress) as bar:
        search = Search(cfg, backend, run_dir, store, on_event=bar.event)
        search.save_config(backend_spec, task_names, version)
        bar.attach(search)
        if workers <= 1:
            state = search.work()
        else:
            ctx = multiprocessing.get_context("spawn")
            gpus = _cuda_count() if backend_spec.get("kind") == "train_eval" else 0
            procs = [
                ctx.Process(
                    target=_worker_entry,
                    args=(storage, cfg.name, str(run_dir), i % gpus if gpus else None, workers),
                )
                for i in range(workers)
            ]
            for p in procs:
                p.start()
            try:
                while any(p.is_alive() for p in procs):
                    bar.refresh()
                    time.sleep(1.0)
            finally:
                for p in procs:
                    p.join(timeout=5)
            bad = [p.exitcode for p in procs if p.exitcode not in (0, None)]
            if bad:
                raise CapfloorError(
                    f"{len(bad)} worker process(es) exited with {bad} (rerun to resume the study)"
                )
            state = search.state()
        bar.refresh()
    return state
