"""Training one MINERVA policy on demonstrations: the loop and its resumable checkpoints."""

from capfloor.configs.train import (
    LONG_SUITE_WEIGHT,
    TrainConfig,
    build_model_config,
    default_image_sizes,
    default_suite_weights,
    is_long_horizon_suite,
    model_config_for,
    task_id_count,
)
from capfloor.train.checkpoint import STATE_FORMAT
from capfloor.train.loop import lr_at, train

__all__ = [
    "LONG_SUITE_WEIGHT",
    "STATE_FORMAT",
    "TrainConfig",
    "build_model_config",
    "default_image_sizes",
    "default_suite_weights",
    "is_long_horizon_suite",
    "lr_at",
    "model_config_for",
    "task_id_count",
    "train",
]
