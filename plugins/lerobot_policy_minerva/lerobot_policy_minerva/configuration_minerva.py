"""``MinervaConfig`` for lerobot: ``--policy.type=minerva`` in ``lerobot-train`` and ``lerobot-eval``.

It mirrors :class:`minerva_models.MinervaConfig` field for field, except for what lerobot already
knows from the dataset: the camera views (the ``observation.images.*`` input features, in their
order), the state and action sizes (``observation.state``, ``action``) and the task list (the
dataset's tasks, in ``task_index`` order, filled in when the policy is first built from a dataset).
:meth:`MinervaConfig.model_config` turns it into the ``minerva_models`` config the policy is built
from. The defaults are the paper's MINERVA-0.5M (``minerva_models.PRESETS["minerva-0.5m"]``);
``--policy.preset=minerva-0.09m`` takes another preset's network shape.

Normalisation happens in lerobot's processor steps (``processor_minerva.py``): state by mean/std,
action by min/max to [-1, 1], images as they come ([0, 1] floats). The ``minerva_models`` policy
inside keeps identity statistics, so the same weights read the same normalised numbers either way.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

import minerva_models as mm

__all__ = ["MinervaConfig", "DATA_FIELDS", "PRESET_FIELDS"]

DATA_FIELDS = ("views", "state_dim", "action_dim", "n_tasks")
"""``minerva_models.MinervaConfig`` fields that come from the dataset's features and tasks."""

PRESET_FIELDS = (
    "cnn_widths",
    "cnn_blocks",
    "n_keypoints",
    "view_feature_dim",
    "task_embed_dim",
    "state_hidden_dim",
    "head_width",
    "head_depth",
    "head_mlp_ratio",
    "token_mixer",
    "token_mlp_ratio",
    "n_heads",
    "adaln",
    "conditioning",
    "time_embed_dim",
    "noise_temperature",
)
"""The network's shape: what ``preset`` sets (image size, head type and objective stay the user's)."""

_PAPER = mm.PRESETS["minerva-0.5m"]


@PreTrainedConfig.register_subclass("minerva")
@dataclass
class MinervaConfig(PreTrainedConfig):
    """MINERVA as a lerobot policy. Each architecture field is documented on
    :class:`minerva_models.MinervaConfig`; the lerobot-only fields:

    Args:
        preset: a ``minerva_models.PRESETS`` name; its values replace every field of
            ``PRESET_FIELDS`` still at this class's default (a field given on the command line wins).
        task_instructions: the task of each task id (the dataset's ``task_index`` order). Filled from
            the dataset when the policy is built; at inference ``batch["task"]`` strings are looked up
            here (case and surrounding whitespace ignored) when the batch has no ``task_index``.
        execution: how ``select_action`` turns chunks into actions: a ``minerva_models.EXECUTORS``
            name. ``temporal_ensembling`` (replan every step) is the paper's.
        temporal_ensemble_coeff: exponential weight decay per step of age (temporal ensembling).
        n_action_steps: actions executed per chunk for ``chunking``, ``bid`` and ``rtc``.
        optimizer_*, scheduler_*: AdamW with linear warm-up and cosine decay, as ``capfloor train``
            (lerobot shortens the schedule to the run's ``--steps`` when that is shorter).
        history_grad: backpropagate into the encoder through the older observation frames too
            (``minerva_models.MinervaPolicy.history_grad``; on, as in ``capfloor train``).
    """

    preset: str | None = None

    n_obs_steps: int = _PAPER.n_obs_steps
    chunk_size: int = _PAPER.chunk_size
    image_size: int = _PAPER.image_size
    crop_size: int = _PAPER.crop_size
    cnn_widths: tuple[int, ...] = _PAPER.cnn_widths
    cnn_blocks: tuple[int, ...] = _PAPER.cnn_blocks
    n_keypoints: int = _PAPER.n_keypoints
    view_feature_dim: int = _PAPER.view_feature_dim
    task_embed_dim: int = _PAPER.task_embed_dim
    state_hidden_dim: int = _PAPER.state_hidden_dim
    head: str = _PAPER.head
    head_width: int = _PAPER.head_width
    head_depth: int = _PAPER.head_depth
    head_mlp_ratio: float = _PAPER.head_mlp_ratio
    token_mixer: str = _PAPER.token_mixer
    token_mlp_ratio: float = _PAPER.token_mlp_ratio
    n_heads: int = _PAPER.n_heads
    adaln: str = _PAPER.adaln
    conditioning: str = _PAPER.conditioning
    time_embed_dim: int = _PAPER.time_embed_dim
    # lerobot's batches carry no frame index once they pass the processors, so there is no progress
    # target to train the auxiliary head on.
    progress_head: bool = False
    progress_weight: float = _PAPER.progress_weight
    flow_steps: int = _PAPER.flow_steps
    flow_beta_alpha: float = _PAPER.flow_beta_alpha
    flow_beta_beta: float = _PAPER.flow_beta_beta
    noise_temperature: float = _PAPER.noise_temperature
    state_std_floor: float = _PAPER.state_std_floor

    task_instructions: list[str] = field(default_factory=list)

    execution: str = "temporal_ensembling"
    temporal_ensemble_coeff: float = 0.01
    n_action_steps: int = 1

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    optimizer_lr: float = 1e-4
    optimizer_weight_decay: float = 1e-4
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 500
    scheduler_decay_steps: int = 30_000
    scheduler_decay_lr: float = 0.0
    history_grad: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        self.cnn_widths = tuple(self.cnn_widths)
        self.cnn_blocks = tuple(self.cnn_blocks)
        if self.preset is not None:
            self._apply_preset()
        if self.execution not in mm.EXECUTORS:
            raise ValueError(
                f"MinervaConfig.execution={self.execution!r} is not a strategy (choose one of "
                f"{', '.join(mm.EXECUTORS)})"
            )
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(
                f"MinervaConfig.n_action_steps={self.n_action_steps} must be in "
                f"1..chunk_size={self.chunk_size}"
            )
        if self.scheduler_warmup_steps < 0 or self.scheduler_decay_steps < 1:
            raise ValueError(
                f"MinervaConfig scheduler_warmup_steps={self.scheduler_warmup_steps} must be >= 0 and "
                f"scheduler_decay_steps={self.scheduler_decay_steps} >= 1"
            )
        # the minerva_models config checks every architecture field (MinervaError is a ValueError)
        mm.MinervaConfig(**self._model_fields(), n_tasks=max(1, len(self.task_instructions)))

    def _apply_preset(self) -> None:
        if self.preset not in mm.PRESETS:
            raise ValueError(
                f"MinervaConfig.preset={self.preset!r} is not a preset "
                f"(choose one of {', '.join(mm.PRESETS)})"
            )
        chosen = mm.PRESETS[self.preset]
        defaults = type(self).__dataclass_fields__
        for name in PRESET_FIELDS:
            if getattr(self, name) == defaults[name].default:
                setattr(self, name, getattr(chosen, name))

    def _model_fields(self) -> dict:
        names = [f for f in mm.MinervaConfig.__dataclass_fields__ if f not in DATA_FIELDS]
        return {name: getattr(self, name) for name in names}

    @property
    def view_names(self) -> tuple[str, ...]:
        """Camera names in input-feature order: ``observation.images.<view>`` -> ``<view>``."""
        prefix = f"{OBS_IMAGES}."
        return tuple(key.removeprefix(prefix) for key in self.image_features)

    def model_config(self) -> mm.MinervaConfig:
        """The ``minerva_models`` config of the policy, with views, sizes and tasks from the features."""
        self.validate_features()
        if not self.task_instructions:
            raise ValueError(
                "MinervaConfig.task_instructions is empty (build the policy from a dataset, or pass "
                "--policy.task_instructions='[\"task 0\", ...]')"
            )
        return mm.MinervaConfig(
            **self._model_fields(),
            views=self.view_names,
            state_dim=self.robot_state_feature.shape[0],
            action_dim=self.action_feature.shape[0],
            n_tasks=len(self.task_instructions),
        )

    def validate_features(self) -> None:
        if not self.image_features:
            raise ValueError(
                f"MINERVA needs at least one camera ({OBS_IMAGES}.<view> input feature); the inputs are "
                f"{sorted(self.input_features or {})}"
            )
        if self.robot_state_feature is None:
            raise ValueError(f"MINERVA needs a {OBS_STATE!r} input feature")
        if self.action_feature is None:
            raise ValueError(f"MINERVA needs an {ACTION!r} output feature")
        shapes = {tuple(ft.shape) for ft in self.image_features.values()}
        if any(len(s) != 3 or s[0] != 3 for s in shapes):
            raise ValueError(f"MINERVA's cameras must be RGB (3, H, W) images, got shapes {sorted(shapes)}")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
        )

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.n_obs_steps, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
