"""Tiny MINERVA configs and batches shared by the tests (CPU, milliseconds).

It sits at the top of tests/ so that every test tree imports it by name (``from _minerva_tiny import
tiny_config``): the rootdir conftest puts this folder on ``sys.path``.
"""

from __future__ import annotations

import torch

from minerva_models import MinervaConfig

TINY = dict(
    image_size=36,
    crop_size=32,
    n_tasks=3,
    chunk_size=8,
    cnn_widths=(8, 8, 16, 16),
    cnn_blocks=(1, 1, 1, 1),
    n_keypoints=8,
    view_feature_dim=8,
    task_embed_dim=8,
    state_hidden_dim=8,
    head_width=16,
    n_heads=2,
    time_embed_dim=8,
    flow_steps=3,
)


def tiny_config(**overrides) -> MinervaConfig:
    return MinervaConfig(**{**TINY, **overrides})


def tiny_batch(
    cfg: MinervaConfig, b: int = 4, seed: int = 0, size: int | None = None
) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    s = cfg.image_size if size is None else size
    pad = torch.zeros(b, cfg.chunk_size, dtype=torch.bool)
    pad[0, -3:] = True
    return {
        "observation.images": torch.randint(
            0, 256, (b, cfg.n_obs_steps, cfg.n_views, 3, s, s), generator=g, dtype=torch.uint8
        ),
        "observation.state": torch.randn(b, cfg.n_obs_steps, cfg.state_dim, generator=g) * 3 + 1,
        "action": torch.rand(b, cfg.chunk_size, cfg.action_dim, generator=g) * 4 - 2,
        "action_is_pad": pad,
        "task_index": torch.arange(b) % cfg.n_tasks,
        "progress": torch.rand(b, generator=g),
    }


STATS = {
    "observation.state": {"mean": [1.0] * 8, "std": [3.0] * 8},
    "action": {"min": [-2.0] * 7, "max": [2.0] * 7},
}
