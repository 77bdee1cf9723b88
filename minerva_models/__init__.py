"""MINERVA: minimal visuomotor policies (pure torch + safetensors; imports nothing from capfloor).

Quick tour::

    from minerva_models import MinervaPolicy, get_preset, make_executor, save_checkpoint, load_checkpoint
    cfg = get_preset("minerva-0.5m", head="l1", n_tasks=20, image_size=72, crop_size=64)
    policy = MinervaPolicy(cfg, seed=0)
    policy.set_normalization({"observation.state": {"mean": m, "std": s}, "action": {"min": lo, "max": hi}})
    out = policy.compute_loss(batch)             # {"loss": tensor, ...}
    ex = make_executor("temporal_ensembling", policy)
    ex.reset(task_index); action = ex.act(obs)

See :mod:`minerva_models.policy` for the batch layout and the parameter-count convention,
:mod:`minerva_models.presets` for the family, :mod:`minerva_models.executors` for the strategies.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Each public name and the module that defines it, imported on first use (PEP 562): importing the
# package, or a torch-free module of it such as ``minerva_models.registry``, does not load torch,
# so a program can still choose torch's threading (OMP_WAIT_POLICY) before it does.
_EXPORTS = {
    "MinervaConfig": "config",
    "MinervaPolicy": "policy",
    "MinervaError": "errors",
    "PRESETS": "presets",
    "PRESET_PARAMS": "presets",
    "get_preset": "presets",
    "config_from_mapping": "presets",
    "scale_config": "presets",
    "save_checkpoint": "checkpoint",
    "load_checkpoint": "checkpoint",
    "CheckpointInfo": "checkpoint",
    "FORMAT_VERSION": "checkpoint",
    "make_executor": "executors",
    "EXECUTORS": "executors",
    "Executor": "executors",
    "TemporalEnsembler": "executors",
    "count_parameters": "policy",
}

__all__ = [
    "MinervaConfig",
    "MinervaPolicy",
    "MinervaError",
    "PRESETS",
    "PRESET_PARAMS",
    "get_preset",
    "config_from_mapping",
    "scale_config",
    "save_checkpoint",
    "load_checkpoint",
    "CheckpointInfo",
    "FORMAT_VERSION",
    "make_executor",
    "EXECUTORS",
    "Executor",
    "TemporalEnsembler",
    "count_parameters",
]

if TYPE_CHECKING:
    from minerva_models.checkpoint import FORMAT_VERSION, CheckpointInfo, load_checkpoint, save_checkpoint
    from minerva_models.config import MinervaConfig
    from minerva_models.errors import MinervaError
    from minerva_models.executors import EXECUTORS, Executor, TemporalEnsembler, make_executor
    from minerva_models.policy import MinervaPolicy, count_parameters
    from minerva_models.presets import PRESET_PARAMS, PRESETS, config_from_mapping, get_preset, scale_config


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'minerva_models' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"minerva_models.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
