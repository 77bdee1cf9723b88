"""The paper's model family as presets, and width scaling.

Each preset is a :class:`MinervaConfig` at the LIBERO setting (40 tasks, two views, 144 px resized /
128 px crops, 8-D state, 7-D actions, chunk 16, two observation steps, flow head). Total inference
parameters (progress head excluded; see :func:`minerva_models.count_parameters`) at that setting,
flow head / L1 head, against the paper:

=============  ===============================  =====================  =====
preset         what the paper fixes             ours (flow / l1)       paper
=============  ===============================  =====================  =====
minerva-0.09m  the 0.5M scaled by width 0.23    90,863 / 89,207        0.09M
minerva-0.24m  the 0.5M scaled by width 0.554   241,031 / 238,675      0.24M
minerva-0.5m   CNN 32/64/112/160, 48 kp, W 96   543,080 / 539,624      0.54M
minerva-1m     CNN 40/80/160/224, 64 kp, W 128  991,688 / 987,432      0.99M
minerva-5m     full-width CNN, attention head   4,890,824 / 4,884,168  4.89M
minerva-10m    the 5M with per-block AdaLN      9,663,368 / 9,656,712  9.66M
=============  ===============================  =====================  =====

The internal sizes the paper does not give (blocks per stage, per-view feature dim, task-embedding
dim, state-MLP width, channel-MLP ratio, the 5M/10M CNN and head widths) were searched with an
analytic parameter count so that all six presets land within 1% for both heads. The vision encoder
is 0.29M of the 0.5M model and 0.478M of the 1M model (the paper: about 0.49M). The count does not
depend on the image size (spatial softmax) and only weakly on ``n_tasks`` (``task_embed_dim``
parameters per task).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from minerva_models.config import MinervaConfig
from minerva_models.errors import MinervaError

__all__ = ["PRESETS", "PRESET_PARAMS", "config_from_mapping", "get_preset", "scale_config"]


def _round_to(x: float, q: int, minimum: int) -> int:
    return max(minimum, int(round(x / q)) * q)


def scale_config(
    cfg: MinervaConfig,
    width: float = 1.0,
    vision: float | None = None,
    head: float | None = None,
    channel_multiple: int = 4,
) -> MinervaConfig:
    """Shrink (or grow) a config along the family's width axis.

    ``width`` multiplies the CNN stage widths (rounded to multiples of ``channel_multiple``, at least
    4), the number of keypoints (rounded) and the head width (rounded to a multiple of 4, and of
    ``n_heads`` for attention). ``vision`` / ``head`` override the multiplier for the encoder / head
    side alone (the paper's budget-allocation axis). Everything else is kept. The presets use
    multiples of 4; a multiple of 8 trains faster on CPU (oneDNN) kernels: one training step of
    CNN 20/44/72/104 takes 1.6x as long as one of 24/48/72/104.
    """
    mv = width if vision is None else vision
    mh = width if head is None else head
    cm = channel_multiple
    if isinstance(cm, bool) or not isinstance(cm, int) or cm < 1:
        raise MinervaError(f"scale_config channel_multiple={cm!r} must be a positive int (e.g. 8)")
    for name, m in (("width", width), ("vision", mv), ("head", mh)):
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not m > 0:
            raise MinervaError(f"scale_config {name}={m!r} must be a positive number (e.g. width=0.5)")
    q_head = 4
    if cfg.token_mixer == "attention":
        q_head = cfg.n_heads * 4 // _gcd(cfg.n_heads, 4)
    return cfg.replace(
        cnn_widths=tuple(_round_to(c * mv, channel_multiple, 4) for c in cfg.cnn_widths),
        n_keypoints=max(4, int(round(cfg.n_keypoints * mv))),
        head_width=_round_to(cfg.head_width * mh, q_head, q_head),
    )


def _gcd(a: int, b: int) -> int:
    while b:
        a, b = b, a % b
    return a


_BASE_05M = MinervaConfig(
    cnn_widths=(32, 64, 112, 160),
    cnn_blocks=(1, 2, 2, 4),
    n_keypoints=48,
    view_feature_dim=32,
    task_embed_dim=48,
    state_hidden_dim=16,
    head_width=96,
    head_mlp_ratio=1.0,
)
_BASE_5M = MinervaConfig(
    cnn_widths=(64, 128, 256, 384),
    cnn_blocks=(1, 2, 3, 3),
    n_keypoints=96,
    view_feature_dim=256,
    task_embed_dim=32,
    state_hidden_dim=64,
    head_width=224,
    head_mlp_ratio=2.0,
    token_mixer="attention",
    n_heads=4,
    noise_temperature=1.0,
)

PRESETS: dict[str, MinervaConfig] = {
    "minerva-0.09m": scale_config(_BASE_05M, width=0.23),
    "minerva-0.24m": scale_config(_BASE_05M, width=0.554),
    "minerva-0.5m": _BASE_05M,
    "minerva-1m": MinervaConfig(
        cnn_widths=(40, 80, 160, 224),
        cnn_blocks=(1, 1, 3, 4),
        n_keypoints=64,
        view_feature_dim=32,
        task_embed_dim=32,
        state_hidden_dim=32,
        head_width=128,
        head_mlp_ratio=2.0,
    ),
    "minerva-5m": _BASE_5M,
    "minerva-10m": dataclasses.replace(_BASE_5M, adaln="per_block"),
}
"""Name -> config at the LIBERO setting. Sub-1M presets sample at noise temperature 0.85, the rest at 1."""

PRESET_PARAMS: dict[str, float] = {
    "minerva-0.09m": 0.09e6,
    "minerva-0.24m": 0.24e6,
    "minerva-0.5m": 0.54e6,
    "minerva-1m": 0.99e6,
    "minerva-5m": 4.89e6,
    "minerva-10m": 9.66e6,
}
"""The paper's total parameter count of each preset (the tests hold ours within 2%)."""


def config_from_mapping(data: dict[str, Any], source: str = "model config") -> MinervaConfig:
    """A model file's config: ``{"base": <preset>, <field>: <value>, ...}``; the fields override the preset.

    ``base`` is required: ``MinervaConfig()``'s defaults are not any preset (617k parameters against the
    0.5M preset's 540k, with other CNN blocks, feature and embedding sizes), so a file that changed one
    field of "the defaults" would silently change several others.
    """
    if not isinstance(data, dict):
        raise MinervaError(f"{source} must be a mapping of MinervaConfig fields with a base: preset")
    fields = dict(data)
    base = fields.pop("base", None)
    if base is None:
        raise MinervaError(
            f"{source} names no base: preset (add e.g. 'base: minerva-0.5m'; its fields then override "
            f"that preset; presets: {', '.join(PRESETS)})"
        )
    return get_preset(str(base), **fields)


def get_preset(name: str, **overrides: Any) -> MinervaConfig:
    """A preset by name with field overrides, e.g. ``get_preset("minerva-0.5m", head="l1", n_tasks=20)``."""
    if name not in PRESETS:
        raise MinervaError(f"unknown preset {name!r} (choose one of {', '.join(PRESETS)})")
    return PRESETS[name].replace(**overrides)
