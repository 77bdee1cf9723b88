"""Checkpoint directories: ``model.safetensors``, ``config.json``, ``stats.json``, ``tasks.json``.

``config.json`` holds ``{"format_version": 1, "config": {...MinervaConfig...}, "extra": {...}}``;
``stats.json`` the normalisation statistics (also stored as buffers in the weights, which win on
load); ``tasks.json`` the task-id map ``{"0": "instruction", ...}``. Nothing is pickled. A directory
with a missing file or an unknown format version fails with a one-line :class:`MinervaError`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from minerva_models.config import MinervaConfig
from minerva_models.errors import MinervaError
from minerva_models.policy import MinervaPolicy

__all__ = ["FORMAT_VERSION", "CHECKPOINT_FILES", "CheckpointInfo", "save_checkpoint", "load_checkpoint"]

FORMAT_VERSION = 1
CHECKPOINT_FILES = ("model.safetensors", "config.json", "stats.json", "tasks.json")


@dataclass
class CheckpointInfo:
    """What a checkpoint carries besides the policy."""

    path: Path
    format_version: int
    task_map: dict[int, str] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


def save_checkpoint(
    directory: str | Path,
    policy: MinervaPolicy,
    task_map: dict[int, str] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``policy`` to ``directory`` (created if needed); returns the directory.

    Save the plain module, not a ``torch.compile`` wrapper. ``extra`` must be JSON-serialisable.
    """
    from safetensors.torch import save_file

    if not isinstance(policy, MinervaPolicy):
        raise MinervaError(
            f"save_checkpoint needs a MinervaPolicy, got {type(policy).__name__} (pass the module before "
            "torch.compile / DDP wrapping, e.g. model._orig_mod or model.module)"
        )
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().to("cpu").contiguous().clone() for k, v in policy.state_dict().items()}
    save_file(state, str(out / "model.safetensors"), metadata={"format_version": str(FORMAT_VERSION)})
    meta = {"format_version": FORMAT_VERSION, "config": policy.config.to_dict(), "extra": extra or {}}
    try:
        text = json.dumps(meta, indent=2)
    except TypeError as exc:
        raise MinervaError(
            f"checkpoint extra is not JSON-serialisable: {exc} (pass plain numbers/strings)"
        ) from None
    (out / "config.json").write_text(text + "\n")
    (out / "stats.json").write_text(json.dumps(policy.get_normalization(), indent=2) + "\n")
    tasks = {str(int(k)): str(v) for k, v in (task_map or {}).items()}
    (out / "tasks.json").write_text(json.dumps(tasks, indent=2) + "\n")
    return out


def load_checkpoint(
    directory: str | Path, device: str | torch.device = "cpu"
) -> tuple[MinervaPolicy, CheckpointInfo]:
    """Read a checkpoint directory: ``(policy in eval mode on device, CheckpointInfo)``."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(directory)
    if not path.is_dir():
        raise MinervaError(
            f"checkpoint {str(path)!r} is not a directory (pass a dir written by save_checkpoint)"
        )
    for name in CHECKPOINT_FILES:
        if not (path / name).is_file():
            raise MinervaError(f"checkpoint {str(path)!r} has no {name} (re-save it with save_checkpoint)")
    meta = _read_json(path / "config.json")
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if version != FORMAT_VERSION:
        raise MinervaError(
            f"checkpoint {str(path)!r} has format_version={version!r}, this minerva_models reads "
            f"{FORMAT_VERSION} (re-train, or load it with the version that wrote it)"
        )
    if "config" not in meta:
        raise MinervaError(f"checkpoint {str(path)!r} config.json has no 'config' (re-save it)")
    cfg = MinervaConfig.from_dict(meta["config"])
    policy = MinervaPolicy(cfg)
    try:
        state = load_file(str(path / "model.safetensors"))
    except (SafetensorError, OSError) as exc:
        raise MinervaError(
            f"checkpoint {str(path)!r} model.safetensors is unreadable: {exc} (re-save it)"
        ) from None
    try:
        missing, unexpected = policy.load_state_dict(state, strict=False)
    except RuntimeError:  # shape mismatches
        missing, unexpected = ["(tensor shapes differ)"], []
    if missing or unexpected:
        raise MinervaError(
            f"checkpoint {str(path)!r} weights do not match its config (missing {sorted(missing)[:3]}, "
            f"unexpected {sorted(unexpected)[:3]}; re-save it)"
        )
    tasks_raw = _read_json(path / "tasks.json")
    try:
        task_map = {int(k): str(v) for k, v in tasks_raw.items()}
    except (AttributeError, ValueError):
        raise MinervaError(
            f"checkpoint {str(path)!r} tasks.json is not an id -> instruction map (re-save it)"
        ) from None
    policy.to(device).eval()
    info = CheckpointInfo(
        path=path, format_version=version, task_map=task_map, extra=dict(meta.get("extra") or {})
    )
    return policy, info


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MinervaError(f"{str(path)!r} is not valid JSON: {exc} (re-save the checkpoint)") from None
