"""The search's entry points: ``capfloor search`` (:func:`run_search`) and ``capfloor worker``
(:func:`run_worker`), with the local worker processes and the ``teacher: auto`` training."""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from pathlib import Path
from typing import Any

from capfloor.common.dataset_root import looks_like_repo_id, resolve_dataset_root
from capfloor.common.errors import CapfloorError
from capfloor.common.storage import open_storage, quiet_optuna
from capfloor.configs.study import StudyConfig, study_from_dict
from capfloor.demos.ensure import ensure_demos
from capfloor.demos.record import default_demos_study
from capfloor.search.backend import make_backend
from capfloor.search.bar import search_bar
from capfloor.search.decision import FloorState, decide_floor
from capfloor.search.floor_int8 import measure_floor_int8
from capfloor.search.floor_lerobot import export_floor_lerobot
from capfloor.search.multiknob import decoupled_knobs, multiknob_state
from capfloor.search.records import TrialRecord, same_trial_checkpoint
from capfloor.search.runner import Search
from capfloor.search.storage import ATTR_BACKEND, ATTR_CONFIG, check_task_list
from capfloor.search.train_eval import TrainEvalBackend

__all__ = [
    "QUANTIZE",
    "floor_checkpoint",
    "floor_latency_of",
    "measure_floor_latency",
    "run_search",
    "run_worker",
]

# ``capfloor search --quantize``: what the floor is also exported as and timed at the end ("none": off)
QUANTIZE = ("int8", "none")
ATTR_QUANTIZE = "capfloor_quantize"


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


def _check_inputs(cfg: StudyConfig, taskset) -> None:
    """Fail before anything is written: the simulator runs here, the demos are on this machine (or are
    recorded on first use) and a teacher checkpoint exists. Without the check, a search without its
    data wrote ``runs/<study>/`` and started trial 0000 before the training found no dataset."""
    ok, why = taskset.available()
    if not ok:
        raise CapfloorError(f"task set {taskset.name!r} cannot run its simulator here ({why})")
    if cfg.teacher not in (None, "auto") and not (Path(cfg.teacher) / "config.json").is_file():
        raise CapfloorError(
            f"teacher checkpoint {cfg.teacher!r} not found (pass a checkpoint dir from `capfloor train`, "
            "or --teacher auto)"
        )
    dataset = cfg.train.get("dataset")
    if dataset is None and default_demos_study(cfg.tasks, taskset) is not None:
        return  # recorded on first use, as the study's own demos section does
    if dataset is not None and cfg.demos is not None:
        return
    dataset = dataset if dataset is not None else taskset.dataset
    if dataset is None:
        raise CapfloorError(
            f"task set {taskset.name!r} names no default demos (pass `--set train.dataset=DIR` with a "
            "LeRobot v3 root, or set train.dataset in a study file and pass --study FILE)"
        )
    if Path(dataset).expanduser().exists():
        resolve_dataset_root(dataset)  # a cut-off recording or a directory that is no dataset says so
        return
    try:
        resolve_dataset_root(dataset)
    except CapfloorError as exc:
        scripted = taskset.make_expert is not None
        if looks_like_repo_id(str(dataset)):
            how = f"download them: `huggingface-cli download {dataset} --repo-type dataset`, or"
            if scripted:  # no hub needed: the scripted expert records the same schema
                out = f"data/{cfg.tasks}"
                how += (
                    f" record them here: `capfloor demos {cfg.tasks} --out {out}` and add "
                    f"`--set train.dataset={out}`, or"
                )
        else:
            how = f"record them: `capfloor demos {cfg.tasks} --out {dataset}`, or"
        raise CapfloorError(
            f"task set {taskset.name!r} has no demos here: {str(dataset)!r} is neither a local dataset nor "
            f"in the Hugging Face cache ({how} point `--set train.dataset=DIR` at a LeRobot v3 root)"
        ) from exc


def run_worker(storage_spec: str | None, study_name: str, run_dir: Path | None = None) -> FloorState:
    """Join an existing study (``capfloor worker``): its config and backend come from the storage."""
    import optuna

    quiet_optuna()
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / study_name
    storage = open_storage(storage_spec, run_dir, create=False)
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
    bench_floor: bool = True,
    quantize: str | None = None,
) -> FloorState:
    """``capfloor search``: create or resume the study, run ``workers`` local workers, return the floor.

    ``quantize="int8"``: the floor's measurement (``bench_floor``) also quantizes its ONNX export to
    int8, calibrated on the study's demos, and times it; stored in the study, so a resumed search
    without it keeps it (``"none"`` turns it off); None: as stored, else off."""
    quiet_optuna()
    if quantize is not None and quantize not in QUANTIZE:
        raise CapfloorError(f"--quantize {quantize} (choose one of {', '.join(QUANTIZE)})")
    run_dir = Path(run_dir) if run_dir is not None else Path("runs") / cfg.name
    backend_spec = backend_spec or {"kind": "train_eval"}
    taskset = task_names = None
    version = 1
    if backend_spec.get("kind") == "train_eval":
        from capfloor.tasksets.registry import get_taskset

        taskset = get_taskset(cfg.tasks)  # an unknown task set fails before anything is written
        _check_inputs(cfg, taskset)
        task_names = [t.name for t in taskset.tasks]
        version = taskset.version
    run_dir.mkdir(parents=True, exist_ok=True)
    if workers > 1 and storage == ":memory:":
        raise CapfloorError(
            "--workers > 1 needs a shared storage (leave --storage out for the run-dir journal)"
        )
    store = open_storage(storage, run_dir)
    if backend_spec.get("kind") == "train_eval":
        check_task_list(store, cfg, task_names, run_dir, version)
        ensure_demos(cfg, taskset)
        default = default_demos_study(cfg.tasks, taskset) if "dataset" not in cfg.train else None
        if default is not None:  # the trials' default demos, recorded once here rather than by each trial
            ensure_demos(default, taskset)
        if cfg.teacher == "auto":
            cfg = _train_teacher(cfg, run_dir)
    backend = make_backend(cfg, backend_spec)
    (run_dir / "study.json").write_text(json.dumps(cfg.to_dict(), indent=1))
    with search_bar(cfg, progress) as bar:
        search = Search(cfg, backend, run_dir, store, on_event=bar.event)
        search.save_config(backend_spec, task_names, version)
        quantize = _stored_quantize(search.study, quantize)
        bar.attach(search)
        if workers <= 1:
            state = search.work()
        else:
            gpus = _cuda_count() if backend_spec.get("kind") == "train_eval" else 0
            _run_local_workers(storage, cfg.name, run_dir, workers, gpus, bar)
            state = search.state()
        bar.refresh()
    if bench_floor:
        # done or stopped with a best-so-far floor (trial budget spent): either way the run hands back
        # a checkpoint, so its deployment cost goes with it; a resumed search re-measures a new floor
        # (a backend that trains no checkpoints, the oracle's, has none to measure)
        _measure_floor(search.records(), cfg, run_dir, quantize)
    return state


def _run_local_workers(storage: str | None, study: str, run_dir: Path, workers: int, gpus: int, bar) -> None:
    """``workers`` spawned worker processes on the study (GPU ``i % gpus`` each, if any), refreshing
    the bar until all exit.

    Raises:
        CapfloorError: a worker exited with an error (the study is kept: rerun to resume it).
    """
    ctx = multiprocessing.get_context("spawn")
    procs = [
        ctx.Process(
            target=_worker_entry, args=(storage, study, str(run_dir), i % gpus if gpus else None, workers)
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
        raise CapfloorError(f"{len(bad)} worker process(es) exited with {bad} (rerun to resume the study)")


def _measure_floor(records: list[TrialRecord], cfg: StudyConfig, run_dir: Path, quantize: str | None) -> None:
    """The floor's latency and sizes, and its lerobot ``pretrained_model``; with ``quantize="int8"``
    also its int8 closed-loop success."""
    measure_floor_latency(records, cfg, run_dir, quantize=quantize)
    ckpt = floor_checkpoint(records, cfg, run_dir)
    export_floor_lerobot(ckpt, run_dir)
    if quantize == "int8":
        measure_floor_int8(ckpt, cfg.eval.runtime, run_dir, workers=cfg.eval.workers)


def _stored_quantize(study: Any, quantize: str | None) -> str | None:
    """The search's ``--quantize``: as given (and stored in the study), else as a run before stored it."""
    if quantize is None:
        stored = study.user_attrs.get(ATTR_QUANTIZE)
        return stored if stored in QUANTIZE and stored != "none" else None
    if study.user_attrs.get(ATTR_QUANTIZE) != quantize:
        study.set_user_attr(ATTR_QUANTIZE, quantize)
    return None if quantize == "none" else quantize


def floor_checkpoint(records: list[TrialRecord], cfg: StudyConfig, run_dir: Path) -> Path | None:
    """The checkpoint of the floor the report names (the smallest confirmed pass of either phase), its
    lowest training seed; None without a floor."""
    floor = multiknob_state(records, cfg).floor if decoupled_knobs(cfg.space) else None
    floor = floor if floor is not None else decide_floor(records, cfg).floor
    if floor is None:
        return None
    for rec in sorted(floor.records, key=lambda r: r.seed):
        ckpt = Path(run_dir) / "trials" / str(rec.key) / "train" / "checkpoint"
        if (ckpt / "config.json").is_file():
            return ckpt
    return None


def measure_floor_latency(
    records: list[TrialRecord],
    cfg: StudyConfig,
    run_dir: Path,
    steps: int = 100,
    warmup: int = 10,
    quantize: str | None = None,
    calib_frames: int | None = None,
) -> Path | None:
    """The deployable floor: its ONNX export and its CPU latency (PyTorch and ONNX Runtime, 1 and 2
    threads) in ``run_dir/floor/``, ``latency.json`` beside the export, which the report shows.

    ``quantize="int8"``: also its int8 export (``run_dir/floor/onnx-int8``, calibrated on
    ``calib_frames`` windows of the study's ``train.dataset``, else the demos the checkpoint trained
    on) timed the same way; a floor measured before without it is measured again with it."""
    from capfloor.common.threads import call_with_user_wait_policy
    from capfloor.deploy.bench import floor_latency
    from capfloor.deploy.quantize import DEFAULT_CALIB_FRAMES

    ckpt = floor_checkpoint(records, cfg, run_dir)
    if ckpt is None:
        return None
    out = Path(run_dir) / "floor"
    path = out / "latency.json"
    measured = floor_latency_of(run_dir, ckpt)
    if measured is not None and (quantize is None or "onnx-int8" in measured["ms_per_control_step"]):
        return path  # measured when this floor's search ended before
    calib = None
    if quantize is not None and cfg.train.get("dataset") is not None:
        calib = resolve_dataset_root(cfg.train["dataset"])  # the study's own demos
    what = "PyTorch, ONNX Runtime and its int8 export" if quantize else "PyTorch and ONNX Runtime"
    print(f"measuring the floor's CPU latency ({ckpt}): ONNX export, then {what}")
    # timed as a deployment runs it: a training process's threads sleep (capfloor.common.threads)
    result = call_with_user_wait_policy(
        floor_latency,
        ckpt,
        out,
        steps=steps,
        warmup=warmup,
        quantize=quantize,
        calib_demos=calib,
        calib_frames=calib_frames or DEFAULT_CALIB_FRAMES,
    )
    path.write_text(json.dumps(result, indent=1))
    return path


def floor_latency_of(run_dir: Path, checkpoint: Path | None) -> dict[str, Any] | None:
    """``run_dir/floor/latency.json`` if it measured ``checkpoint``; None if it is missing, unreadable
    or of an earlier floor (a resumed search moved it). The exports it names are found in
    ``run_dir/floor/`` when the recorded path (relative to where the search ran) names nothing: the
    run folder was copied or renamed since."""
    path = Path(run_dir) / "floor" / "latency.json"
    if checkpoint is None or not path.is_file():
        return None
    try:
        latency = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not same_trial_checkpoint(latency.get("checkpoint"), checkpoint):
        return None
    for key in ("onnx_export", "onnx_int8_export"):
        recorded = latency.get(key)
        here = path.parent / Path(recorded).name if recorded else None
        if here is not None and not Path(recorded).exists() and here.exists():
            latency[key] = str(here)
    return latency
