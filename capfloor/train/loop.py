"""Train one MINERVA policy on a task set's demonstrations (the paper's recipe, resumable).

AdamW (fused) with linear warm-up and cosine decay, a fixed step budget, per-suite loss weights (long-horizon
suites 3x for sub-1M models, as in the paper), the progress auxiliary loss, an optional frozen
teacher for distillation, bf16 autocast on CUDA and gradient clipping. This module is the loop
(:func:`train`); the run's config and model config are :mod:`capfloor.configs.train`, the files it
reads and writes in ``out_dir`` :mod:`capfloor.train.checkpoint`.

``out_dir`` layout::

    train_config.json   the resolved TrainConfig (a resume must match it)
    log.jsonl           one JSON line per ``log_every`` steps, then a final "summary" line
    state/              training state at the last periodic checkpoint: model + AdamW moments
                        (+ the weight average with ``ema``) as safetensors, step, lr and RNG
                        (state.json); exact resume reads it
    checkpoint/         the model at that step, a minerva_models checkpoint (with ``ema``: the
                        weight average, :mod:`capfloor.train.ema`); the final one when done

Example::

    cfg = TrainConfig(tasks="tabletop", dataset=None, model=get_preset("minerva-0.09m", ...), steps=2000)
    checkpoint = train(cfg, Path("runs/t0"))
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.configs.train import (
    TrainConfig,
    check_model_matches,
    default_suite_weights,
)
from capfloor.train.checkpoint import (
    JsonlLog,
    check_resume_config,
    load_state,
    save_model,
    save_state,
)
from capfloor.train.ema import WeightAverage

if TYPE_CHECKING:
    from minerva_models import MinervaConfig

__all__ = ["train", "lr_at"]


def lr_at(step: int, lr: float, steps: int, warmup: int) -> float:
    """Learning rate for optimiser step ``step`` (0-based): linear warm-up, then cosine decay to 0."""
    if warmup > 0 and step < warmup:
        return lr * (step + 1) / warmup
    progress = (step - warmup) / max(1, steps - warmup)
    return lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def _default_dataset(tasks: str, taskset) -> str:
    """The task set's default demos (``taskset.dataset``), recorded first where the default study
    records them on first use (tabletop's ``data/tabletop``, with the quick study's demos section),
    so that ``capfloor train`` needs no ``--dataset`` where ``capfloor search`` needs none."""
    from capfloor.demos.ensure import ensure_demos
    from capfloor.demos.record import default_demos_study

    if taskset.dataset is None:
        raise CapfloorError(f"task set {taskset.name!r} has no default dataset (pass --dataset)")
    study = default_demos_study(tasks, taskset)
    if study is not None:
        ensure_demos(study, taskset)
    return taskset.dataset


def _resolve_device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise CapfloorError(f"device {name!r} requested but CUDA is not available (use --device cpu)")
    return torch.device(name)


def _load_teacher(path: str, model: MinervaConfig, task_map: dict[int, str], device):
    from minerva_models import load_checkpoint

    teacher, info = load_checkpoint(path)
    t = teacher.config
    mismatch = [
        f"{name}={getattr(t, name)} vs {getattr(model, name)}"
        for name in ("n_obs_steps", "chunk_size", "state_dim", "action_dim", "n_tasks", "views")
        if getattr(t, name) != getattr(model, name)
    ]
    teacher_tasks = {int(k): v for k, v in info.task_map.items()}
    if teacher_tasks != task_map:
        mismatch.append("its task map differs from the task set's")
    if mismatch:
        raise CapfloorError(
            f"teacher {path} does not fit the student: {', '.join(mismatch)} "
            "(distil from a teacher trained on this task set)"
        )
    teacher.to(device).eval()
    for p in teacher.parameters():
        p.requires_grad_(False)
    return teacher


def _to_device(batch: dict[str, np.ndarray], device) -> dict[str, Any]:
    import torch

    out = {}
    for key, value in batch.items():
        tensor = torch.from_numpy(np.ascontiguousarray(value))
        if device.type == "cuda":
            tensor = tensor.pin_memory().to(device, non_blocking=True)
        out[key] = tensor
    return out


def _progress_bar(enabled: bool):
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from capfloor.common.progress import Progress

    return Progress(
        TextColumn("[bold]train"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]}"),
        TextColumn("{task.fields[sps]} samples/s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        disable=not enabled,
    )


@dataclass
class _Run:
    """What the loop reads and updates, built by :func:`_prepare`."""

    cfg: TrainConfig
    out_dir: Path
    device: Any
    policy: Any
    optimizer: Any
    average: Any  # capfloor.train.ema.WeightAverage with cfg.ema, else None
    teacher: Any
    sampler: Any
    task_map: dict[int, str]
    extra: dict[str, Any]  # written into each checkpoint's info
    log: JsonlLog
    n_params: int
    start_step: int
    elapsed: float  # seconds trained before this process, from the resumed state
    samples_done: int


@dataclass
class _Clock:
    """Seconds spent waiting for batches and computing, and the losses of the current log window."""

    window_start: float
    wait_s: float = 0.0
    compute_s: float = 0.0
    window_loss: list[float] = field(default_factory=list)


def train(cfg: TrainConfig, out_dir: Path, progress: bool = True) -> Path:
    """Train (or resume) ``cfg`` in ``out_dir``; return the final checkpoint dir.

    If ``out_dir`` holds a training state of the same config, training continues from it exactly
    (model, optimiser, learning-rate schedule, RNG, batch sequence and step), so an interrupted run
    and an uninterrupted one produce the same loss sequence on CPU. A finished run returns at once.

    Raises:
        CapfloorError: bad inputs (dataset, task set, teacher, config mismatch) and a NaN/inf loss;
            on a non-finite loss the last periodic checkpoint is left in place.
    """
    from capfloor.common.cpu_memory import retain_freed_memory

    retain_freed_memory()  # large feature maps stay in the heap between steps (1.78-2.34x at 128 px)
    out_dir = Path(out_dir)
    resuming = (out_dir / "state" / "state.json").is_file()
    if (out_dir / "train_config.json").is_file():
        check_resume_config(out_dir, cfg)
    final = out_dir / "checkpoint"
    done_marker = out_dir / "done.json"
    if done_marker.is_file() and (final / "config.json").is_file():
        return final
    run = _prepare(cfg, out_dir, resuming, progress)
    clock = _loop(run, progress)
    summary = _summary(run, clock)
    run.log.write(summary)
    done_marker.write_text(json.dumps(summary, indent=1) + "\n")
    return final


def _prepare(cfg: TrainConfig, out_dir: Path, resuming: bool, progress: bool) -> _Run:
    """Load the demos, build the policy, teacher and optimiser, restore a saved state or record the
    config, and open the log: everything before the first step, in an order the RNG depends on."""
    import torch

    from capfloor.data.batches import WindowSampler
    from capfloor.tasksets.registry import get_taskset

    taskset = get_taskset(cfg.tasks)
    check_model_matches(cfg.model, taskset)
    data = _load_data(cfg, taskset, progress)
    out_dir.mkdir(parents=True, exist_ok=True)  # only now: a refused run leaves no empty directory
    task_map = {t.task_id: t.instruction for t in taskset.tasks}
    suite_of = np.array([t.suite for t in taskset.tasks])

    device = _resolve_device(cfg.device)
    policy, model_cfg, n_params = _build_policy(cfg, data, device)
    weights, frame_weight = _suite_weights(cfg, suite_of, data.task_id, n_params)
    teacher = _load_teacher(cfg.teacher, model_cfg, task_map, device) if cfg.teacher else None

    # fused: one kernel for all parameters instead of ~10 small ops per tensor; the same AdamW update up
    # to float rounding (measured: the 0.54M preset's optimiser step 27 -> 4.5 ms on one CPU thread)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
    average = WeightAverage(policy) if cfg.ema else None
    start_step, elapsed, samples_done = 0, 0.0, 0
    if resuming:
        meta = load_state(out_dir, policy, optimizer, device, average)
        start_step, elapsed, samples_done = meta["step"], meta["elapsed_s"], meta["samples"]
    else:
        (out_dir / "train_config.json").write_text(json.dumps(cfg.to_dict(), indent=1) + "\n")
    log = JsonlLog(out_dir / "log.jsonl", start_step)
    extra = {
        "tasks": taskset.name,
        "dataset": str(data.root),
        "data_resolution": data.data_resolution,
        "view_keys": data.view_keys,
        "seed": cfg.seed,
        "steps": cfg.steps,
        "teacher": cfg.teacher,
        "suite_weights": weights,
        "tasks_present": data.tasks_present,  # evaluation leaves out tasks trained without demos
    }
    if start_step == 0:
        log.write(
            {
                "event": "start",
                "params": n_params,
                "frames": len(data),
                "episodes": data.n_episodes,
                "device": str(device),
                "suite_weights": weights,
                "compile": cfg.compile,
            }
        )
    sampler = WindowSampler(
        data, model_cfg.n_obs_steps, model_cfg.chunk_size, cfg.batch_size, cfg.seed, frame_weight=frame_weight
    )
    return _Run(
        cfg=cfg,
        out_dir=out_dir,
        device=device,
        policy=policy,
        optimizer=optimizer,
        average=average,
        teacher=teacher,
        sampler=sampler,
        task_map=task_map,
        extra=extra,
        log=log,
        n_params=n_params,
        start_step=start_step,
        elapsed=elapsed,
        samples_done=samples_done,
    )


def _load_data(cfg: TrainConfig, taskset, progress: bool):
    """The run's demos (``cfg.dataset``, else the task set's default, recorded on first use)."""
    from capfloor.data.load import load_demos

    dataset = cfg.dataset or _default_dataset(cfg.tasks, taskset)
    return load_demos(
        dataset,
        taskset,
        cfg.model.image_size,
        view_map=cfg.view_map,
        progress=progress,
        crop_size=cfg.model.crop_size,
    )


def _build_policy(cfg: TrainConfig, data, device) -> tuple[Any, MinervaConfig, int]:
    """The seeded student on ``device`` in train mode, its model config and parameter count."""
    import torch

    from minerva_models import MinervaPolicy, count_parameters

    torch.manual_seed(cfg.seed)
    model_cfg = cfg.model.replace(progress_weight=cfg.progress_weight)
    policy = MinervaPolicy(model_cfg)
    policy.set_normalization(data.stats)
    policy.to(device).train()
    policy.history_grad = cfg.history_grad
    n_params = count_parameters(policy)["total"]
    if cfg.compile:
        policy.compile_hot_paths()  # compiles at the first step; state-dict keys stay those of policy
    return policy, model_cfg, n_params


def _suite_weights(
    cfg: TrainConfig, suite_of: np.ndarray, frame_task: np.ndarray, n_params: int
) -> tuple[dict[str, float], np.ndarray | None]:
    """The per-suite loss weights and, where any differs from 1, the sampling weight of each frame."""
    weights = cfg.suite_weights
    if weights is None:
        weights = default_suite_weights(sorted(set(suite_of.tolist())), n_params)
    frame_weight = None
    if any(w != 1.0 for w in weights.values()):
        per_task = np.array([float(weights.get(s, 1.0)) for s in suite_of])
        frame_weight = per_task[frame_task]
    return weights, frame_weight


def _loop(run: _Run, progress: bool) -> _Clock:
    """Step from ``run.start_step`` to ``cfg.steps``, logging and checkpointing on schedule."""
    import torch

    from capfloor.data.batches import Prefetcher

    cfg = run.cfg
    warmup = cfg.resolved_warmup
    autocast = (
        torch.autocast("cuda", dtype=torch.bfloat16)
        if run.device.type == "cuda"
        else torch.autocast("cpu", enabled=False)
    )
    clock = _Clock(window_start=time.perf_counter())
    step = run.start_step
    with _progress_bar(progress) as bar, Prefetcher(run.sampler, run.start_step, cfg.steps) as batches:
        job = bar.add_task("train", total=cfg.steps, completed=run.start_step, loss="-", sps="-")
        it = iter(batches)
        while step < cfg.steps:
            t0 = time.perf_counter()
            got_step, batch = next(it)
            t1 = time.perf_counter()
            assert got_step == step
            batch = _to_device(batch, run.device)
            lr = lr_at(step, cfg.lr, cfg.steps, warmup)
            value, grad_norm, out = _optimise(run, batch, step, lr, autocast)
            if run.average is not None:
                run.average.update(step)
            t2 = time.perf_counter()
            clock.wait_s += t1 - t0
            clock.compute_s += t2 - t1
            clock.window_loss.append(value)
            step += 1
            run.samples_done += cfg.batch_size
            if step % cfg.log_every == 0 or step == cfg.steps:
                record = _log_window(run, clock, step, lr, grad_norm, out)
                sps = record["samples_per_s"]
                bar.update(job, completed=step, loss=f"{record['loss']:.4f}", sps=f"{sps:.0f}")
            if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                run_s = run.elapsed + clock.wait_s + clock.compute_s
                save_state(run.out_dir, run.policy, run.optimizer, step, run_s, run.samples_done, run.average)
                _save_checkpoint(run, step)
    return clock


def _save_checkpoint(run: _Run, step: int) -> None:
    """The model checkpoint at ``step``: the weight average with ``cfg.ema``, else the live weights."""
    extra = {**run.extra, "step": step, "ema": run.average is not None}
    swapped = run.average.swapped_in(run.policy) if run.average is not None else contextlib.nullcontext()
    with swapped:
        save_model(run.out_dir, run.policy, run.task_map, extra)


def _optimise(run: _Run, batch: dict[str, Any], step: int, lr: float, autocast) -> tuple[float, float, dict]:
    """One AdamW step at ``lr``; return the loss, the gradient norm before clipping and the loss terms.

    Raises:
        CapfloorError: the loss is NaN or infinite (before the update, so the model stays finite).
    """
    import torch

    cfg, policy, optimizer = run.cfg, run.policy, run.optimizer
    for group in optimizer.param_groups:
        group["lr"] = lr
    with autocast:
        out = policy.compute_loss(batch, teacher=run.teacher, distill_weight=cfg.distill_weight)
    loss = out["loss"]
    value = float(loss.detach())
    if not math.isfinite(value):
        kept = (step // cfg.checkpoint_every) * cfg.checkpoint_every
        where = (
            f"the last good checkpoint (step {kept}) is kept in {run.out_dir}"
            if kept
            else "no checkpoint yet"
        )
        raise CapfloorError(
            f"loss became {value} at step {step + 1} ({where}; lower --lr or check the data's stats)"
        )
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = (
        float(torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.grad_clip))
        if cfg.grad_clip > 0
        else float("nan")
    )
    optimizer.step()
    return value, grad_norm, out


def _log_window(run: _Run, clock: _Clock, step: int, lr: float, grad_norm: float, out: dict) -> dict:
    """Write the log line of the window ending at ``step``, start the next window, return the line."""
    now = time.perf_counter()
    sps = len(clock.window_loss) * run.cfg.batch_size / max(now - clock.window_start, 1e-9)
    record = {
        "step": step,
        "loss": float(np.mean(clock.window_loss)),
        "lr": lr,
        "grad_norm": grad_norm,
        "samples_per_s": sps,
        "data_wait_share": clock.wait_s / max(clock.wait_s + clock.compute_s, 1e-9),
    }
    record.update({k: float(v) for k, v in out.items() if k != "loss" and isinstance(v, (int, float))})
    run.log.write(record)
    clock.window_loss, clock.window_start = [], now
    return record


def _summary(run: _Run, clock: _Clock) -> dict[str, Any]:
    """The run's closing "summary" log line (also written to ``done.json``)."""
    import torch

    cfg = run.cfg
    total = clock.wait_s + clock.compute_s
    return {
        "event": "summary",
        "steps": cfg.steps,
        "params": run.n_params,
        "resumed_from": run.start_step,
        "train_s": total,
        "samples_per_s": (cfg.steps - run.start_step) * cfg.batch_size / max(total, 1e-9),
        "data_wait_share": clock.wait_s / max(total, 1e-9),
        "torch_threads": torch.get_num_threads(),
        "load_avg": os.getloadavg()[0],
    }
