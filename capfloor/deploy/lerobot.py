"""Checkpoints to and from lerobot's ``pretrained_model`` format (the ``lerobot_policy_minerva`` plugin).

A lerobot ``pretrained_model`` directory, as ``lerobot-train`` saves one::

    config.json                                   the plugin's MinervaConfig ("type": "minerva")
    model.safetensors                             the policy's weights (the minerva_models model as "model.*")
    policy_preprocessor.json                      rename, batch, device, normalizer steps
    policy_preprocessor_step_3_normalizer_processor.safetensors
    policy_postprocessor.json                     unnormalizer, device steps
    policy_postprocessor_step_0_unnormalizer_processor.safetensors

lerobot normalises in its processors and the plugin's model keeps identity statistics; a capfloor
checkpoint keeps them in the model. The two conversions move the statistics across: state mean/std
(the std floored as ``minerva_models`` does), action min/max. Weights are copied unchanged.
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError

__all__ = ["export_lerobot", "import_lerobot", "is_lerobot_pretrained", "capfloor_checkpoint"]

_STATE, _ACTION, _IMAGES = "observation.state", "action", "observation.images"
_PREPROCESSOR = "policy_preprocessor.json"
_NORMALIZER = "normalizer_processor"
_INSTALL = "pip install -e plugins/lerobot_policy_minerva, or scripts/setup.sh"


def _plugin() -> Any:
    try:
        import lerobot_policy_minerva
    except ImportError as exc:
        raise CapfloorError(
            f"the lerobot plugin lerobot_policy_minerva is not installed: {exc} ({_INSTALL})"
        ) from None
    return lerobot_policy_minerva


def is_lerobot_pretrained(path: str | Path) -> bool:
    """Whether ``path`` is a lerobot ``pretrained_model`` directory (its config.json names a policy type)."""
    config = Path(path) / "config.json"
    if not config.is_file():
        return False
    try:
        meta = json.loads(config.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        return False
    return isinstance(meta, dict) and "type" in meta and "format_version" not in meta


def export_lerobot(checkpoint_dir: str | Path, out_dir: str | Path) -> Path:
    """Write the capfloor checkpoint ``checkpoint_dir`` as a lerobot ``pretrained_model`` dir ``out_dir``.

    ``lerobot-eval --policy.path=OUT`` and ``make_policy`` load the result (with the plugin installed).
    """
    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature

    from minerva_models import load_checkpoint

    plugin = _plugin()
    model, info = load_checkpoint(checkpoint_dir)
    cfg = model.config
    missing = [i for i in range(cfg.n_tasks) if i not in info.task_map]
    if missing:
        raise CapfloorError(
            f"checkpoint {str(checkpoint_dir)!r} has no instruction for task ids {missing[:5]} "
            "(lerobot looks tasks up by instruction; re-train with `capfloor train`)"
        )
    resolution = int((info.extra or {}).get("data_resolution") or cfg.image_size)
    inputs = {
        f"{_IMAGES}.{view}": PolicyFeature(type=FeatureType.VISUAL, shape=(3, resolution, resolution))
        for view in cfg.views
    }
    inputs[_STATE] = PolicyFeature(type=FeatureType.STATE, shape=(cfg.state_dim,))
    outputs = {_ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(cfg.action_dim,))}
    arch = {k: v for k, v in cfg.to_dict().items() if k not in plugin.configuration_minerva.DATA_FIELDS}
    arch["cnn_widths"], arch["cnn_blocks"] = tuple(cfg.cnn_widths), tuple(cfg.cnn_blocks)
    config = plugin.MinervaConfig(
        **arch,
        device="cpu",
        input_features=inputs,
        output_features=outputs,
        task_instructions=[info.task_map[i] for i in range(cfg.n_tasks)],
        push_to_hub=False,
    )
    policy = plugin.MinervaPolicy(config)
    stats = model.get_normalization()
    policy.model.load_state_dict(model.state_dict())
    # lerobot's processors normalise: the model inside the plugin keeps identity statistics
    policy.model.set_normalization(
        {
            _STATE: {"mean": [0.0] * cfg.state_dim, "std": [1.0] * cfg.state_dim},
            _ACTION: {"min": [-1.0] * cfg.action_dim, "max": [1.0] * cfg.action_dim},
        }
    )
    dataset_stats = {k: {s: torch.tensor(v) for s, v in d.items()} for k, d in stats.items()}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(out)
    pre, post = plugin.make_minerva_pre_post_processors(config, dataset_stats=dataset_stats)
    pre.save_pretrained(out)
    post.save_pretrained(out)
    return out


def import_lerobot(pretrained_dir: str | Path, out_dir: str | Path, taskset: Any = None) -> Path:
    """Write the lerobot-trained MINERVA in ``pretrained_dir`` as a capfloor checkpoint dir ``out_dir``.

    Its task ids are the training dataset's ``task_index``. With a ``taskset``, the task-embedding rows
    are reordered (and restricted) to that task set's ids, matched by instruction, so that a policy
    trained on a dataset that orders its tasks otherwise (or holds more of them) evaluates on it.
    """
    import numpy as np
    from lerobot.processor import NormalizerProcessorStep, PolicyProcessorPipeline

    from minerva_models import save_checkpoint

    path = Path(pretrained_dir)
    if not path.is_dir():
        raise CapfloorError(f"{str(path)!r} is not a directory (pass a lerobot pretrained_model dir)")
    if not is_lerobot_pretrained(path):
        raise CapfloorError(
            f"{str(path)!r} is not a lerobot pretrained_model dir (its config.json names no policy type; "
            "pass <lerobot-train output>/checkpoints/<step>/pretrained_model)"
        )
    kind = json.loads((path / "config.json").read_text())["type"]
    if kind != "minerva":
        raise CapfloorError(f"{str(path)!r} holds a lerobot {kind!r} policy (only type 'minerva' converts)")
    plugin = _plugin()
    for name in ("model.safetensors", _PREPROCESSOR):
        if not (path / name).is_file():
            raise CapfloorError(f"{str(path)!r} has no {name} (save the policy with lerobot-train)")
    policy = plugin.MinervaPolicy.from_pretrained(path, strict=True)
    config = policy.config
    pre = PolicyProcessorPipeline.from_pretrained(path, config_filename=_PREPROCESSOR)
    normalizers = [s for s in pre.steps if isinstance(s, NormalizerProcessorStep)]
    if len(normalizers) != 1:
        raise CapfloorError(f"{str(path)!r} preprocessor has {len(normalizers)} normalizer steps, expected 1")
    normalizer = normalizers[0]
    modes = {t.value: m.value for t, m in normalizer.norm_map.items()}
    if modes.get("STATE") != "MEAN_STD" or modes.get("ACTION") != "MIN_MAX":
        raise CapfloorError(
            f"{str(path)!r} normalises {modes} (capfloor reads STATE MEAN_STD and ACTION MIN_MAX, the "
            "plugin's default normalization_mapping)"
        )
    stats = normalizer.stats
    for key, names in ((_STATE, ("mean", "std")), (_ACTION, ("min", "max"))):
        if key not in stats or any(n not in stats[key] for n in names):
            raise CapfloorError(f"{str(path)!r} normalizer has no {key} {'/'.join(names)} statistics")
    std = np.asarray(stats[_STATE]["std"], dtype=np.float64) + normalizer.eps  # lerobot divides by std + eps
    model = policy.model
    model.set_normalization(
        {
            _STATE: {"mean": np.asarray(stats[_STATE]["mean"]), "std": std},
            _ACTION: {"min": np.asarray(stats[_ACTION]["min"]), "max": np.asarray(stats[_ACTION]["max"])},
        }
    )
    shapes = {tuple(ft.shape) for ft in config.image_features.values()}
    extra: dict[str, Any] = {"source": "lerobot", "lerobot_dir": path.name}
    if len(shapes) == 1 and (shape := shapes.pop())[1] == shape[2]:
        extra["data_resolution"] = int(shape[1])
    task_map = dict(enumerate(config.task_instructions))
    if taskset is not None:
        model, task_map = _reorder_tasks(model, task_map, taskset, path)
    return save_checkpoint(out_dir, model, task_map=task_map, extra=extra)


def _reorder_tasks(
    model: Any, task_map: dict[int, str], taskset: Any, path: Path
) -> tuple[Any, dict[int, str]]:
    """``model`` with task-embedding row i for ``taskset.tasks[i]`` (found by instruction in ``task_map``)."""
    import torch

    from capfloor.tasksets.base import normalize_instruction
    from minerva_models import MinervaPolicy

    rows = {normalize_instruction(text): i for i, text in task_map.items()}
    missing = [t.instruction for t in taskset.tasks if normalize_instruction(t.instruction) not in rows]
    if missing:
        raise CapfloorError(
            f"{str(path)!r} was not trained on {len(missing)} task(s) of {taskset.name!r}, e.g. "
            f"{missing[0]!r} (evaluate on the task set it was trained for)"
        )
    order = [rows[normalize_instruction(t.instruction)] for t in taskset.tasks]
    if order == list(range(len(task_map))):
        return model, task_map
    reordered = MinervaPolicy(model.config.replace(n_tasks=len(order)))
    state = model.state_dict()
    state["task_embed.weight"] = state["task_embed.weight"][torch.tensor(order)]
    reordered.load_state_dict(state)
    return reordered, {t.task_id: task_map[j] for t, j in zip(taskset.tasks, order, strict=True)}


@contextlib.contextmanager
def capfloor_checkpoint(path: str | Path, tasks: str | None = None) -> Iterator[str]:
    """``path`` itself for a capfloor checkpoint; a lerobot ``pretrained_model`` dir converted into a
    temporary capfloor checkpoint (removed on exit) otherwise, its task ids those of task set ``tasks``."""
    if not is_lerobot_pretrained(path):
        yield str(path)
        return
    from capfloor.tasksets.registry import get_taskset

    taskset = get_taskset(tasks) if tasks else None
    with tempfile.TemporaryDirectory(prefix="capfloor-lerobot-") as tmp:
        yield str(import_lerobot(path, Path(tmp) / "checkpoint", taskset=taskset))
