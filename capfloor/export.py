"""``capfloor export``: a checkpoint in another runtime's format, by format name."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from capfloor.errors import CapfloorError
from capfloor.export_lerobot import export_lerobot

__all__ = ["EXPORTERS", "export_checkpoint"]

EXPORTERS: dict[str, Callable[[str | Path, str | Path], Path]] = {
    "lerobot": export_lerobot,
}
"""Format name -> ``exporter(checkpoint_dir, out_dir) -> out_dir``."""


def export_checkpoint(checkpoint_dir: str | Path, fmt: str, out_dir: str | Path) -> Path:
    """Write the checkpoint ``checkpoint_dir`` in format ``fmt`` to ``out_dir``; returns ``out_dir``."""
    if fmt not in EXPORTERS:
        raise CapfloorError(f"unknown export format {fmt!r} (choose one of {', '.join(EXPORTERS)})")
    return EXPORTERS[fmt](checkpoint_dir, out_dir)
