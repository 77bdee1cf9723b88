"""The MINERVA policy family (placeholder until the minerva_models work lands)."""


class MinervaError(ValueError):
    """A bad config or checkpoint; the message is one line naming the problem and the fix."""


__all__ = ["MinervaError"]
