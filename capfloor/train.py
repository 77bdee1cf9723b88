"""Train one MINERVA policy on a task set's demonstrations (the paper's recipe, resumable).

AdamW (fused) with linear warm-up and cosine decay, a fixed step budget, per-suite loss weights (long-horizon
suites 3x for sub-1M models, as in the paper), the progress auxiliary loss, an optional frozen
teacher for distillation, bf16 autocast on CUDA and gradient clipping.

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

import dataclasses
import json
import math
import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from capfloor.errors import CapfloorError

if TYPE_CHECKING:
    from minerva_models import MinervaConfig

__all__ = [
    "TrainConfig",
    "train",
    "lr_at",
    "default_suite_weights",
    "default_image_sizes",
    "build_model_config",
    "model_config_for",
    "STATE_FORMAT",
]

STATE_FORMAT = 1
LONG_SUITE_WEIGHT = 3.0
# Fields that may change between a run and its resume without changing what is computed.
_RESUME_FREE_FIELDS = ("checkpoint_every", "log_every", "device", "compile")


@dataclass
class TrainConfig:
    """One training run.

    Attributes:
        tasks: task set name (or ``module:factory``); fixes the task ids, views and sizes.
        dataset: LeRobot v3 dataset root or cached repo id; ``None`` uses the task set's default,
            recorded on first use where the task set's default study records it (``data/tabletop``).
        model: the policy's config; its ``n_tasks``/``views``/``state_dim``/``action_dim`` must match
            the task set (:func:`model_config_for` fills them in).
        steps: optimiser steps (the budget).
        batch_size: windows per step (the paper: 128).
        lr: peak AdamW learning rate (the paper: 1e-4).
        warmup_steps: linear warm-up steps; ``None`` uses ``min(500, steps // 20)``.
        weight_decay: AdamW weight decay.
        grad_clip: max global gradient norm (``0`` disables clipping).
        seed: seeds initialisation, batch sampling, crops and flow noise.
        suite_weights: loss weight per suite name; ``None`` uses :func:`default_suite_weights`
            (long-horizon suites 3x for models under 1M parameters). Unlisted suites weigh 1.
        progress_weight: weight of the progress auxiliary loss (``0`` turns it off); overrides
            ``model.progress_weight``.
        teacher: a minerva_models checkpoint dir to distil from (frozen), or ``None``.
        distill_weight: lambda of the distillation term.
        checkpoint_every: steps between periodic checkpoints (a resume restarts from the last one).
        device: ``"auto"`` (CUDA if available, else CPU), ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.
        log_every: steps between log lines and progress-bar updates.
        view_map: ``{dataset view: our view}`` for datasets whose camera names the aliases miss.
        compile: run the loss and its backward through ``torch.compile``
            (:meth:`MinervaPolicy.compile_hot_paths`): the same random draws and the same loss up to
            float rounding, checkpoints unchanged. Off by default: measured on a shared 2-core CPU
            (``benchmarks/train_throughput.py --compare``) it trained only 1.1-1.3x faster after a
            compile of many minutes that every new model width pays again.
    """

    tasks: str
    dataset: str | None
    model: MinervaConfig
    steps: int = 2000
    batch_size: int = 128
    lr: float = 1e-4
    warmup_steps: int | None = None
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    seed: int = 0
    suite_weights: dict[str, float] | None = None
    progress_weight: float = 0.1
    teacher: str | None = None
    distill_weight: float = 1.0
    checkpoint_every: int = 1000
    device: str = "auto"
    log_every: int = 50
    view_map: dict[str, str] | None = None
    compile: bool = False

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "checkpoint_every", "log_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise CapfloorError(f"TrainConfig.{name}={value!r} must be an integer >= 1")
        if self.warmup_steps is not None and (
            not isinstance(self.warmup_steps, int) or self.warmup_steps < 0
        ):
            raise CapfloorError(
                f"TrainConfig.warmup_steps={self.warmup_steps!r} must be an integer >= 0 or None"
            )
        for name, positive in (
            ("lr", True),
            ("weight_decay", False),
            ("grad_clip", False),
            ("progress_weight", False),
            ("distill_weight", False),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise CapfloorError(f"TrainConfig.{name}={value!r} must be a finite number")
            if value < 0 or (positive and value == 0):
                raise CapfloorError(f"TrainConfig.{name}={value!r} must be {'> 0' if positive else '>= 0'}")
            setattr(self, name, float(value))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise CapfloorError(f"TrainConfig.seed={self.seed!r} must be an integer >= 0")
        if self.suite_weights is not None:
            bad = {
                k: v for k, v in self.suite_weights.items() if not isinstance(v, (int, float)) or not v > 0
            }
            if bad:
                raise CapfloorError(
                    f"TrainConfig.suite_weights has non-positive weights {bad} (use numbers > 0)"
                )
        if not isinstance(self.compile, bool):
            raise CapfloorError(f"TrainConfig.compile={self.compile!r} must be true or false")
        if not (self.device in ("auto", "cpu", "cuda") or self.device.startswith("cuda:")):
            raise CapfloorError(f"TrainConfig.device={self.device!r} must be auto, cpu, cuda or cuda:N")
        if self.teacher is not None and not (Path(self.teacher) / "config.json").is_file():
            raise CapfloorError(
                f"teacher checkpoint {self.teacher!r} not found (pass a checkpoint dir from `train`)"
            )

    @property
    def resolved_warmup(self) -> int:
        return min(500, self.steps // 20) if self.warmup_steps is None else min(self.warmup_steps, self.steps)

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["model"] = self.model.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        from minerva_models import MinervaConfig

        data = dict(data)
        data["model"] = MinervaConfig.from_dict(data["model"])
        return cls(**data)


def lr_at(step: int, lr: float, steps: int, warmup: int) -> float:
    """Learning rate for optimiser step ``step`` (0-based): linear warm-up, then cosine decay to 0."""
    if warmup > 0 and step < warmup:
        return lr * (step + 1) / warmup
    progress = (step - warmup) / max(1, steps - warmup)
    return lr * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))


def is_long_horizon_suite(suite: str) -> bool:
    """LIBERO's libero_10 and any suite named ``*long*`` (tabletop_long)."""
    return "long" in suite or suite in ("libero_10", "10")


def default_suite_weights(suites: list[str], n_params: int) -> dict[str, float]:
    """The paper upweights long-horizon episodes 3x for the sub-1M models."""
    if n_params >= 1_000_000:
        return {}
    return {s: LONG_SUITE_WEIGHT for s in suites if is_long_horizon_suite(s)}


def task_id_count(taskset) -> int:
    """Rows of the task embedding: the task set's ``n_task_ids`` (LIBERO-90: 74 instructions for 90
    tasks) where it has one, else one per task."""
    return int(getattr(taskset, "n_task_ids", None) or len(taskset.tasks))


def model_config_for(taskset, model: MinervaConfig) -> MinervaConfig:
    """``model`` with the task-set-given fields (tasks, views, sizes) set; resolution fields untouched."""
    return model.replace(
        n_tasks=task_id_count(taskset),
        views=tuple(taskset.views),
        state_dim=taskset.state_dim,
        action_dim=taskset.action_dim,
    )


def default_image_sizes(resolution: int) -> tuple[int, int]:
    """(image_size, crop_size) for a camera resolution: the paper's 144/128 ratio, crop at most 128."""
    crop = min(resolution, 128)
    return round(crop * 9 / 8), crop


def build_model_config(
    spec: str, taskset, head: str | None = None, base: MinervaConfig | None = None
) -> MinervaConfig:
    """Resolve ``--model``/``STUDENT``: a preset name, a YAML config file, or a width scale of ``base``.

    Task-set fields (tasks, views, sizes) always come from ``taskset``. A preset gets the task set's
    image and crop sizes (:func:`default_image_sizes`). A YAML file names its ``base:`` preset and the
    fields it changes (``minerva_models.config_from_mapping``; a file without ``base:`` is refused); it
    gets the task set's image and crop sizes unless it names its own.
    """
    from minerva_models import config_from_mapping, get_preset, scale_config

    path = Path(spec)
    if spec.endswith((".yaml", ".yml", ".json")) or path.is_file():
        if not path.is_file():
            raise CapfloorError(f"model config file {spec!r} not found (pass a preset name or a YAML file)")
        import yaml

        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise CapfloorError(f"model config {spec!r} does not parse: {str(exc).splitlines()[0]}") from None
        if not isinstance(raw, dict):
            raise CapfloorError(f"model config {spec!r} must be a mapping of MinervaConfig fields")
        image_size, crop_size = default_image_sizes(taskset.resolution)
        raw.setdefault("image_size", image_size)
        raw.setdefault("crop_size", min(crop_size, raw["image_size"]))
        model = config_from_mapping(raw, source=f"model config {spec!r}")
    else:
        try:
            width = float(spec)
        except ValueError:
            width = None
        if width is not None:
            if base is None:
                raise CapfloorError(
                    f"a width scale ({spec}) needs a base model (use it as the distill STUDENT)"
                )
            model = scale_config(base, width=width)
        else:
            image_size, crop_size = default_image_sizes(taskset.resolution)
            model = get_preset(spec, image_size=image_size, crop_size=crop_size)
    if head is not None:
        model = model.replace(head=head)
    return model_config_for(taskset, model)


def _check_model_matches(model: MinervaConfig, taskset) -> None:
    problems = []
    if model.n_tasks != task_id_count(taskset):
        problems.append(f"n_tasks={model.n_tasks} vs {task_id_count(taskset)} task ids")
    if tuple(model.views) != tuple(taskset.views):
        problems.append(f"views={list(model.views)} vs {list(taskset.views)}")
    if model.state_dim != taskset.state_dim:
        problems.append(f"state_dim={model.state_dim} vs {taskset.state_dim}")
    if model.action_dim != taskset.action_dim:
        problems.append(f"action_dim={model.action_dim} vs {taskset.action_dim}")
    if problems:
        raise CapfloorError(
            f"model config does not fit task set {taskset.name!r}: {', '.join(problems)} "
            "(build it with capfloor.train.model_config_for)"
        )


def _default_dataset(tasks: str, taskset) -> str:
    """The task set's default demos (``taskset.dataset``), recorded first where the default study
    records them on first use (tabletop's ``data/tabletop``, with the quick study's demos section),
    so that ``capfloor train`` needs no ``--dataset`` where ``capfloor search`` needs none."""
    from capfloor.demos import default_demos_study, ensure_demos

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


class _JsonlLog:
    """Append-only JSONL training log that a resume truncates back to the resumed step."""

    def __init__(self, path: Path, resume_step: int):
        self.path = path
        lines = []
        if path.is_file() and resume_step > 0:
            for line in path.read_text().splitlines():
                record = json.loads(line)
                if record.get("event", "step") == "step" and record["step"] <= resume_step:
                    lines.append(line)
        path.write_text("".join(line + "\n" for line in lines))

    def write(self, record: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")


def _save_state(out_dir: Path, policy, optimizer, step: int, elapsed: float, samples_done: int) -> None:
    """Training state as safetensors + JSON (no pickle), swapped in atomically."""
    import torch
    from safetensors.torch import save_file

    tmp = out_dir / "state.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    optim = optimizer.state_dict()
    for index, slots in optim["state"].items():
        for name, value in slots.items():
            tensors[f"optim.{index}.{name}"] = torch.as_tensor(value).detach().cpu().contiguous()
    tensors["rng.torch"] = torch.get_rng_state()
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["rng.cuda"] = torch.cuda.get_rng_state()
    save_file(tensors, str(tmp / "state.safetensors"))
    meta = {
        "format": STATE_FORMAT,
        "step": step,
        "elapsed_s": elapsed,
        "samples": samples_done,
        "param_groups": optim["param_groups"],
    }
    (tmp / "state.json").write_text(json.dumps(meta, indent=1))
    old = out_dir / "state.old"
    shutil.rmtree(old, ignore_errors=True)
    if (out_dir / "state").exists():
        (out_dir / "state").rename(old)
    tmp.rename(out_dir / "state")
    shutil.rmtree(old, ignore_errors=True)


def _load_state(out_dir: Path, policy, optimizer, device) -> dict[str, Any]:
    import torch
    from safetensors.torch import load_file

    meta = json.loads((out_dir / "state" / "state.json").read_text())
    if meta.get("format") != STATE_FORMAT:
        raise CapfloorError(
            f"training state in {out_dir} has format {meta.get('format')}, capfloor writes {STATE_FORMAT} "
            "(start over with a new --out)"
        )
    tensors = load_file(str(out_dir / "state" / "state.safetensors"))
    policy.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value.to(device) if value.dim() > 0 else value
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    torch.set_rng_state(tensors["rng.torch"])
    if "rng.cuda" in tensors and device.type == "cuda":
        torch.cuda.set_rng_state(tensors["rng.cuda"])
    return meta


def _save_model(out_dir: Path, policy, task_map: dict[int, str], extra: dict[str, Any]) -> Path:
    from minerva_models import save_checkpoint

    tmp = out_dir / "checkpoint.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    save_checkpoint(tmp, policy, task_map=task_map, extra=extra)
    final = out_dir / "checkpoint"
    old = out_dir / "checkpoint.old"
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def _check_resume_config(out_dir: Path, cfg: TrainConfig) -> None:
    saved = json.loads((out_dir / "train_config.json").read_text())
    now = json.loads(json.dumps(cfg.to_dict()))
    diff = sorted(
        k for k in set(saved) | set(now) if k not in _RESUME_FREE_FIELDS and saved.get(k) != now.get(k)
    )
    if diff:
        raise CapfloorError(
            f"{out_dir} holds a run with a different config ({', '.join(diff)} differ; "
            "use a new --out to start another run, or the same settings to resume)"
        )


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

    from capfloor.progress import Progress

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

    from capfloor.data import load_demos
    from capfloor.data_batches import Prefetcher, WindowSampler
    from capfloor.tasksets import get_taskset
    from minerva_models import MinervaPolicy, count_parameters

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    resuming = (out_dir / "state" / "state.json").is_file()
    if (out_dir / "train_config.json").is_file():
        _check_resume_config(out_dir, cfg)
    final = out_dir / "checkpoint"
    done_marker = out_dir / "done.json"
    if done_marker.is_file() and (final / "config.json").is_file():
        return final

    taskset = get_taskset(cfg.tasks)
    _check_model_matches(cfg.model, taskset)
    dataset = cfg.dataset or _default_dataset(cfg.tasks, taskset)
    data = load_demos(
        dataset,
        taskset,
        cfg.model.image_size,
        view_map=cfg.view_map,
        progress=progress,
        crop_size=cfg.model.crop_size,
    )
    task_map = {t.task_id: t.instruction for t in taskset.tasks}
    suite_of = np.array([t.suite for t in taskset.tasks])

    device = _resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    model_cfg = cfg.model.replace(progress_weight=cfg.progress_weight)
    policy = MinervaPolicy(model_cfg)
    policy.set_normalization(data.stats)
    policy.to(device).train()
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
        meta = _load_state(out_dir, policy, optimizer, device)
        start_step, elapsed, samples_done = meta["step"], meta["elapsed_s"], meta["samples"]
    else:
        (out_dir / "train_config.json").write_text(json.dumps(cfg.to_dict(), indent=1) + "\n")
    log = _JsonlLog(out_dir / "log.jsonl", start_step)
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
                _save_state(out_dir, policy, optimizer, step, run_s, samples_done)
                _save_model(out_dir, policy, task_map, {**extra, "step": step})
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
