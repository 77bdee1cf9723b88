"""Where a dataset is on disk: a local LeRobot v3 root, or a repo id already in the lerobot or Hugging
Face cache. capfloor never downloads."""

from __future__ import annotations

import re
from pathlib import Path

from capfloor.common.errors import CapfloorError

__all__ = ["resolve_dataset_root", "cached_repo_root", "looks_like_repo_id"]


def resolve_dataset_root(dataset: str | Path) -> Path:
    """A local dataset root, or a repo id already downloaded to the lerobot or Hugging Face cache.

    Never downloads: capfloor runs offline, so a dataset that is not on disk is a user error. A repo
    id is looked up where lerobot's ``LeRobotDataset(repo_id)`` downloads it (``$HF_LEROBOT_HOME/<repo
    id>``), then in the hub cache that ``huggingface-cli download REPO --repo-type dataset`` fills,
    through huggingface_hub's own offline lookup (the snapshot ``refs/main`` names, under
    ``$HF_HUB_CACHE`` or ``$HF_HOME/hub``).
    """
    path = Path(dataset).expanduser()
    if (path / "meta" / "capfloor_demos.partial").exists():
        raise CapfloorError(
            f"dataset {str(path)!r} is a demo recording that was cut off (record it again with "
            "`capfloor demos ... --overwrite`)"
        )
    if (path / "meta" / "info.json").is_file():
        return path
    cached = cached_repo_root(str(dataset)) if looks_like_repo_id(str(dataset)) else None
    if cached is not None:
        return cached
    raise CapfloorError(
        f"dataset {str(dataset)!r} not found (pass a LeRobot v3 dataset root, a repo id already in the "
        "Hugging Face cache, or write demos first with `capfloor demos`)"
    )


def looks_like_repo_id(dataset: str) -> bool:
    """``owner/name`` (which a relative path such as ``data/tabletop`` also is)."""
    return re.fullmatch(r"[\w.-]+/[\w.-]+", dataset) is not None


def cached_repo_root(repo_id: str) -> Path | None:
    """The root of dataset ``repo_id`` in the lerobot or Hugging Face cache, or None; never downloads."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HFValidationError, LocalEntryNotFoundError
    from lerobot.utils.constants import HF_LEROBOT_HOME

    candidates = [Path(HF_LEROBOT_HOME) / repo_id]
    try:
        candidates.append(Path(snapshot_download(repo_id, repo_type="dataset", local_files_only=True)))
    except (LocalEntryNotFoundError, HFValidationError):
        pass
    return next((c for c in candidates if (c / "meta" / "info.json").is_file()), None)
