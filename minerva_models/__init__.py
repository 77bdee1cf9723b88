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

from minerva_models.checkpoint import FORMAT_VERSION, CheckpointInfo, load_checkpoint, save_checkpoint
from minerva_models.config import MinervaConfig
from minerva_models.errors import MinervaError
from minerva_models.executors import EXECUTORS, Executor, TemporalEnsembler, make_executor
from minerva_models.policy import MinervaPolicy, count_parameters
from minerva_models.presets import PRESET_PARAMS, PRESETS, config_from_mapping, get_preset, scale_config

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
