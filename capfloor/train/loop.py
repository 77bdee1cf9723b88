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
                        (safetensors), step, lr and RNG (state.json); exact resume reads it
    checkpoint/         the model at that step, a minerva_models checkpoint; the final one when done

Example::

    cfg = TrainConfig(tasks="tabletop", dataset=None, model=get_preset("minerva-0.09m", ...), steps=2000)
    checkpoint = train(cfg, Path("runs/t0"))
"""

from __future__ import annotations

import json
import math
import os
import time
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
    from capfloor.demos.record import default_demos_study, ensure_demos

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


def train(cfg: TrainConfig, out_dir: Path, progress: bool = True) -> Path:
    """Train (or resume) ``cfg`` in ``out_dir``; return the final checkpoint dir.

    If ``out_dir`` holds a training state of the same config, training continues from it exactly
    (model, optimiser, learning-rate schedule, RNG, batch sequence and step), so an interrupted run
    and an uninterrupted one produce the same loss sequence on CPU. A finished run returns at once.

    Raises:
        CapfloorError: bad inputs (dataset, task set, teacher, config mismatch) and a NaN/inf loss;
            on a non-finite loss the last periodic checkpoint is left in place.
    """
    import torch

    from capfloor.common.cpu_memory import retain_freed_memory
    from capfloor.data.batches import Prefetcher, WindowSampler
    from capfloor.data.load import load_demos
    from capfloor.tasksets.registry import get_taskset
    from minerva_models import MinervaPolicy, count_parameters

    retain_freed_memory()  # large feature maps stay in the heap between steps (1.78-2.34x at 128 px)
    out_dir = Path(out_dir)
    resuming = (out_dir / "state" / "state.json").is_file()
    if (out_dir / "train_config.json").is_file():
        check_resume_config(out_dir, cfg)
    final = out_dir / "checkpoint"
    done_marker = out_dir / "done.json"
    if done_marker.is_file() and (final / "config.json").is_file():
        return final

    taskset = get_taskset(cfg.tasks)
    check_model_matches(cfg.model, taskset)
    dataset = cfg.dataset or _default_dataset(cfg.tasks, taskset)
    data = load_demos(
        dataset,
        taskset,
        cfg.model.image_size,
        view_map=cfg.view_map,
        progress=progress,
        crop_size=cfg.model.crop_size,
    )
    out_dir.mkdir(parents=True, exist_ok=True)  # only now: a refused run leaves no empty directory
    task_map = {t.task_id: t.instruction for t in taskset.tasks}
    suite_of = np.array([t.suite for t in taskset.tasks])

    device = _resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    model_cfg = cfg.model.replace(progress_weight=cfg.progress_weight)
    policy = MinervaPolicy(model_cfg)
    policy.set_normalization(data.stats)
    policy.to(device).train()
    policy.history_grad = cfg.history_grad
    n_params = count_parameters(policy)["total"]
    if cfg.compile:
        policy.compile_hot_paths()  # compiles at the first step; state-dict keys stay those of policy

    weights = cfg.suite_weights
    if weights is None:
        weights = default_suite_weights(sorted(set(suite_of.tolist())), n_params)
    frame_weight = None
    if any(w != 1.0 for w in weights.values()):
        per_task = np.array([float(weights.get(s, 1.0)) for s in suite_of])
        frame_weight = per_task[data.task_id]
    teacher = _load_teacher(cfg.teacher, model_cfg, task_map, device) if cfg.teacher else None

    # fused: one kernel for all parameters instead of ~10 small ops per tensor; the same AdamW update up
    # to float rounding (measured: the 0.54M preset's optimiser step 27 -> 4.5 ms on one CPU thread)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=True)
    start_step, elapsed, samples_done = 0, 0.0, 0
    if resuming:
        meta = load_state(out_dir, policy, optimizer, device)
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
    warmup = cfg.resolved_warmup
    autocast = (
        torch.autocast("cuda", dtype=torch.bfloat16)
        if device.type == "cuda"
        else torch.autocast("cpu", enabled=False)
    )
    wait_s = compute_s = 0.0
    window_loss: list[float] = []
    window_start = time.perf_counter()
    step = start_step
    with _progress_bar(progress) as bar, Prefetcher(sampler, start_step, cfg.steps) as batches:
        job = bar.add_task("train", total=cfg.steps, completed=start_step, loss="-", sps="-")
        it = iter(batches)
        while step < cfg.steps:
            t0 = time.perf_counter()
            got_step, batch = next(it)
            t1 = time.perf_counter()
            assert got_step == step
            batch = _to_device(batch, device)
            lr = lr_at(step, cfg.lr, cfg.steps, warmup)
            for group in optimizer.param_groups:
                group["lr"] = lr
            with autocast:
                out = policy.compute_loss(batch, teacher=teacher, distill_weight=cfg.distill_weight)
            loss = out["loss"]
            value = float(loss.detach())
            if not math.isfinite(value):
                kept = (step // cfg.checkpoint_every) * cfg.checkpoint_every
                where = (
                    f"the last good checkpoint (step {kept}) is kept in {out_dir}"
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
            t2 = time.perf_counter()
            wait_s += t1 - t0
            compute_s += t2 - t1
            window_loss.append(value)
            step += 1
            samples_done += cfg.batch_size
            if step % cfg.log_every == 0 or step == cfg.steps:
                now = time.perf_counter()
                sps = len(window_loss) * cfg.batch_size / max(now - window_start, 1e-9)
                record = {
                    "step": step,
                    "loss": float(np.mean(window_loss)),
                    "lr": lr,
                    "grad_norm": grad_norm,
                    "samples_per_s": sps,
                    "data_wait_share": wait_s / max(wait_s + compute_s, 1e-9),
                }
                record.update(
                    {k: float(v) for k, v in out.items() if k != "loss" and isinstance(v, (int, float))}
                )
                log.write(record)
                bar.update(job, completed=step, loss=f"{record['loss']:.4f}", sps=f"{sps:.0f}")
                window_loss, window_start = [], now
            if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                run_s = elapsed + wait_s + compute_s
                save_state(out_dir, policy, optimizer, step, run_s, samples_done)
                save_model(out_dir, policy, task_map, {**extra, "step": step})
    total = wait_s + compute_s
    summary = {
        "event": "summary",
        "steps": cfg.steps,
        "params": n_params,
        "resumed_from": start_step,
        "train_s": total,
        "samples_per_s": (cfg.steps - start_step) * cfg.batch_size / max(total, 1e-9),
        "data_wait_share": wait_s / max(total, 1e-9),
        "torch_threads": torch.get_num_threads(),
        "load_avg": os.getloadavg()[0],
    }
    log.write(summary)
    done_marker.write_text(json.dumps(summary, indent=1) + "\n")
    return final
