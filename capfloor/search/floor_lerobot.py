"""The floor as a lerobot ``pretrained_model``, written when a search stops.

    run_dir/floor/pretrained_model/        lerobot-eval --policy.path=<this dir> (plugin installed)
        config.json, model.safetensors, policy_{pre,post}processor*.json/.safetensors
        capfloor_source.json               {"checkpoint": the floor's trials/KEY/train/checkpoint}

:func:`capfloor.deploy.lerobot.export_lerobot` does the conversion; this module only places it beside
the floor's ONNX export and keeps it current: a resumed search that moved the floor writes it again,
and one that did not leaves it alone. Without the ``lerobot_policy_minerva`` plugin the export is
skipped with one line saying how to install it; the search's result does not depend on it.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from capfloor.common.errors import CapfloorError
from capfloor.search.records import same_trial_checkpoint

__all__ = ["export_floor_lerobot", "floor_lerobot_of"]

SOURCE = "capfloor_source.json"


def floor_lerobot_of(run_dir: Path, checkpoint: Path | None) -> str | None:
    """``run_dir/floor/pretrained_model`` if it was exported from ``checkpoint``; None if it is
    missing or of an earlier floor."""
    out = Path(run_dir) / "floor" / "pretrained_model"
    if checkpoint is None or not (out / SOURCE).is_file() or not (out / "config.json").is_file():
        return None
    try:
        source = json.loads((out / SOURCE).read_text()).get("checkpoint", "")
    except (OSError, ValueError):
        return None
    return str(out) if same_trial_checkpoint(source, checkpoint) else None


def export_floor_lerobot(checkpoint: Path | None, run_dir: Path) -> str | None:
    """Export the floor ``checkpoint`` into ``run_dir/floor/pretrained_model`` (unless it is there
    already); returns its path, or None without a floor or without the plugin."""
    if checkpoint is None:
        return None
    done = floor_lerobot_of(run_dir, checkpoint)
    if done is not None:
        return done
    from capfloor.deploy.lerobot import export_lerobot

    out = Path(run_dir) / "floor" / "pretrained_model"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".pretrained_model-", dir=out.parent))
    try:
        export_lerobot(checkpoint, tmp)
        (tmp / SOURCE).write_text(json.dumps({"checkpoint": str(checkpoint)}) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except CapfloorError as exc:  # the plugin is not installed: the floor's other outputs stand
        print(f"the floor's lerobot export was skipped: {exc}")
        return None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    print(f"the floor as a lerobot pretrained_model: {out}")
    return str(out)
