"""What one training run is: :class:`TrainConfig`, and the model config it trains.

:func:`build_model_config` resolves ``--model`` (a preset, a YAML file or a width scale) into a
``MinervaConfig`` whose task-set fields (task ids, views, state and action sizes) come from the task set
(:func:`model_config_for`); :func:`default_suite_weights` is the paper's 3x weight on long-horizon
suites for sub-1M models.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from capfloor.common.errors import CapfloorError

if TYPE_CHECKING:
    from minerva_models import MinervaConfig

__all__ = [
    "LONG_SUITE_WEIGHT",
    "TrainConfig",
    "build_model_config",
    "camera_pixels",
    "check_model_matches",
    "default_image_sizes",
    "default_suite_weights",
    "is_long_horizon_suite",
    "model_config_for",
    "task_id_count",
]

LONG_SUITE_WEIGHT = 3.0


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
        history_grad: backpropagate into the encoder through the older observation frames too
            (:attr:`MinervaPolicy.history_grad`; the default). False encodes them without autograd:
            measured on the tabletop recipe, 1.3-1.7x the samples/s at 64 px, but 65% against 73%
            closed-loop success over three seeds at 2,000 steps (docs/results.md, "Rejected and opt-in").
        ema: keep an exponential moving average of the weights (decay ``1 - (1 + step)^-0.75``, capped
            at 0.9999; BatchNorm statistics averaged alike: :mod:`capfloor.train.ema`); checkpoints,
            and so evaluation and export, hold the average. The training itself is unchanged: the
            live weights step exactly as without it.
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
    history_grad: bool = True
    ema: bool = False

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
        for name in ("compile", "history_grad", "ema"):
            if not isinstance(getattr(self, name), bool):
                raise CapfloorError(f"TrainConfig.{name}={getattr(self, name)!r} must be true or false")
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
    return int(taskset.n_task_ids)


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


def camera_pixels(dataset: str | Path | None, demos: Mapping[str, Any] | None = None) -> int | None:
    """The camera pixels a training will read: the study's ``demos.resolution`` when it records its
    demos, else the views of ``dataset`` on disk (its ``meta/info.json``), else None (the task set's
    own resolution applies)."""
    import json

    if demos and demos.get("resolution"):
        return int(demos["resolution"])
    if dataset is None:
        return None
    from capfloor.common.dataset_root import resolve_dataset_root

    try:
        info = json.loads((resolve_dataset_root(dataset) / "meta" / "info.json").read_text())
    except (CapfloorError, OSError, ValueError):
        return None  # not recorded yet, or not a dataset: the training's own checks say so later
    shapes = [f["shape"] for k, f in info.get("features", {}).items() if k.startswith("observation.images.")]
    if not shapes:
        return None
    shape = shapes[0]
    return int(shape[0] if shape[-1] == 3 else shape[-1])


def build_model_config(
    spec: str,
    taskset,
    head: str | None = None,
    base: MinervaConfig | None = None,
    resolution: int | None = None,
) -> MinervaConfig:
    """Resolve ``--model``/``STUDENT``: a preset name, a YAML config file, or a width scale of ``base``.

    Task-set fields (tasks, views, sizes) always come from ``taskset``. A preset gets the image and
    crop sizes (:func:`default_image_sizes`) of ``resolution``, the camera pixels of the demos it
    trains on (:func:`camera_pixels`), or of the task set's own resolution when None. A YAML file
    names its ``base:`` preset and the fields it changes (``minerva_models.config_from_mapping``; a
    file without ``base:`` is refused); it gets the same sizes unless it names its own.
    """
    from minerva_models import config_from_mapping, get_preset, scale_config

    pixels = resolution or taskset.resolution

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
        image_size, crop_size = default_image_sizes(pixels)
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
            image_size, crop_size = default_image_sizes(pixels)
            model = get_preset(spec, image_size=image_size, crop_size=crop_size)
    if head is not None:
        model = model.replace(head=head)
    return model_config_for(taskset, model)


def check_model_matches(model: MinervaConfig, taskset) -> None:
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
