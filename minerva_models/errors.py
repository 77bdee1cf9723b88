"""The one exception type ``minerva_models`` raises for bad configs, inputs and checkpoints."""

from __future__ import annotations

__all__ = ["MinervaError"]


class MinervaError(ValueError):
    """A bad config or checkpoint; the message is one line naming the problem and the fix."""
