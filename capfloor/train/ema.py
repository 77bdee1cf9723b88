"""An exponential moving average of a policy's weights (``TrainConfig.ema``), the diffusion-policy recipe.

After optimiser step ``k`` (0-based) the average moves toward the live weights with decay
``min(0.9999, 1 - (1 + k) ** -0.75)``: 0 at the first step (the average starts as the weights), 0.99
after ~460 steps, 0.9958 at 1,500 (a window of ~240 steps, the cosine schedule's tail), 0.9992 at
12,000. Checkpoints, and so every evaluation and export of a run, hold the averaged weights; the
training state keeps the live ones beside the average, so a resume continues both exactly.

BatchNorm: the encoder's running mean and variance are averaged with the same decay as the weights.
Each running statistic is itself a short average (momentum 0.1) of recent batches under the live
weights; averaging it over the same window as the weights gives statistics of the weights that window
averaged, without the extra forward passes a recomputation over the data would cost at every
checkpoint. Integer buffers (``num_batches_tracked``) are copied.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

__all__ = ["EMA_MAX_DECAY", "EMA_POWER", "WeightAverage", "ema_decay"]

EMA_POWER = 0.75
EMA_MAX_DECAY = 0.9999


def ema_decay(step: int) -> float:
    """The decay applied after 0-based optimiser step ``step``."""
    return min(EMA_MAX_DECAY, 1.0 - (1.0 + step) ** -EMA_POWER)


class WeightAverage:
    """The moving average of ``policy``'s state (parameters and buffers), updated in place."""

    def __init__(self, policy):
        import torch

        self._live = policy.state_dict()  # tensors sharing storage with the module's
        with torch.no_grad():
            self.average = {name: t.detach().clone() for name, t in self._live.items()}

    def update(self, step: int) -> None:
        """Fold the live weights after optimiser step ``step`` into the average."""
        import torch

        weight = 1.0 - ema_decay(step)
        with torch.no_grad():
            for name, live in self._live.items():
                avg = self.average[name]
                if avg.is_floating_point():
                    avg.lerp_(live, weight)
                else:
                    avg.copy_(live)

    def load(self, tensors: dict[str, Any]) -> None:
        """Restore a saved average (:meth:`WeightAverage.average` as saved by the training state)."""
        import torch

        missing = sorted(set(self.average) - set(tensors))
        if missing:
            raise KeyError(f"saved weight average lacks {missing[:3]}")
        with torch.no_grad():
            for name, avg in self.average.items():
                avg.copy_(tensors[name])

    @contextlib.contextmanager
    def swapped_in(self, policy) -> Iterator[None]:
        """Within the block ``policy`` holds the averaged weights; the live ones come back after."""
        import torch

        with torch.no_grad():
            live = {name: t.detach().clone() for name, t in self._live.items()}
            policy.load_state_dict(self.average)
        try:
            yield
        finally:
            with torch.no_grad():
                policy.load_state_dict(live)
