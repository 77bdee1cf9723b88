"""``MinervaConfig``: every architectural, objective and sampling choice of one MINERVA policy.

The defaults are the paper's MINERVA-0.5M at the LIBERO setting (two 144 px views random-cropped to
128 px, 8-D state, 7-D actions, chunks of 16, two observation steps, 40 tasks). Presets and width
scaling live in :mod:`minerva_models.presets`.

A config round-trips through ``to_dict``/``from_dict``, JSON and YAML; tuples come back as tuples.
Validation happens in ``__post_init__`` and raises :class:`MinervaError` naming the field and value.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from minerva_models.errors import MinervaError

__all__ = ["MinervaConfig", "HEADS", "TOKEN_MIXERS", "ADALN_MODES", "CONDITIONINGS"]

HEADS = ("flow", "l1")
TOKEN_MIXERS = ("mlp", "attention")
ADALN_MODES = ("shared", "per_block")
CONDITIONINGS = ("adaln", "film", "concat")


@dataclass
class MinervaConfig:
    """One MINERVA policy.

    Attributes:
        image_size: side (px) images are resized to before cropping; inputs at another size are
            resized inside the policy. The paper: 256 px LIBERO frames resized to 144.
        crop_size: side (px) of the random crop (train) / centre crop (eval) the CNN sees; <= image_size.
        views: camera names, in the order the images' V axis holds them (lerobot
            ``observation.images.<view>``).
        n_obs_steps: observation steps (frames and states) the policy conditions on.
        chunk_size: actions per predicted chunk (H).
        state_dim: size of ``observation.state``.
        action_dim: size of one action.
        n_tasks: rows of the task-id embedding table (the policy's only task conditioning).
        cnn_widths: channels of the four stride-2 CNN stages.
        cnn_blocks: depthwise-separable residual blocks per stage (after the stage's stride-2 layer).
        n_keypoints: spatial-softmax keypoints per view (each gives an (x, y) expectation).
        view_feature_dim: per-view feature size after the per-view linear projection of the keypoints.
        task_embed_dim: size of the task embedding (it also drives the encoder's FiLM layers).
        state_hidden_dim: width and output size of the two-layer state MLP.
        head: objective: ``"flow"`` (conditional flow matching, Euler sampling) or ``"l1"`` (direct
            regression from learned queries, one pass).
        head_width: channels of each action token in the head.
        head_depth: number of head blocks (the paper: 4).
        head_mlp_ratio: hidden size of the per-token channel MLP, as a multiple of ``head_width``.
        token_mixer: how the chunk's tokens exchange information: ``"mlp"`` (token-mixing MLP) or
            ``"attention"`` (self-attention, as in DiT).
        token_mlp_ratio: hidden size of the token-mixing MLP, as a multiple of ``chunk_size``.
        n_heads: attention heads (only with ``token_mixer="attention"``); must divide ``head_width``.
        adaln: ``"shared"`` (one modulation layer for all blocks, plus a learned per-block offset)
            or ``"per_block"`` (one modulation layer per block, as in DiT).
        conditioning: how the observation conditions the head: ``"adaln"`` (AdaLN-Zero: shift, scale
            and gate), ``"film"`` (shift and scale, no gate) or ``"concat"`` (conditioning
            concatenated to every token, plain LayerNorm blocks).
        time_embed_dim: size of the sinusoidal flow-time features; an MLP maps them to ``head_width``
            and adds the result to every action token (flow only).
        progress_head: train an auxiliary episode-progress head (< 9k parameters, never used at
            inference, excluded from the inference parameter count).
        progress_weight: weight of the progress loss when the batch carries ``"progress"``.
        flow_steps: Euler steps of flow sampling at inference.
        flow_beta_alpha: alpha of the Beta distribution tau is drawn from in training.
        flow_beta_beta: beta of that Beta distribution. With ``a_tau = tau*a + (1-tau)*eps``, tau near 0
            is high noise, so beta > alpha tilts training toward high noise (default Beta(1, 1.5)).
        noise_temperature: scale of the initial noise at inference (0.85 for sub-1M presets makes
            sampling mode-seeking; 0 gives the deterministic mean-path sample).
        state_std_floor: smallest state std used in normalisation (constant state dimensions would
            otherwise divide by ~0).
    """

    image_size: int = 144
    crop_size: int = 128
    views: tuple[str, ...] = ("image", "wrist_image")
    n_obs_steps: int = 2
    chunk_size: int = 16
    state_dim: int = 8
    action_dim: int = 7
    n_tasks: int = 40
    cnn_widths: tuple[int, ...] = (32, 64, 112, 160)
    cnn_blocks: tuple[int, ...] = (1, 1, 2, 2)
    n_keypoints: int = 48
    view_feature_dim: int = 64
    task_embed_dim: int = 32
    state_hidden_dim: int = 32
    head: str = "flow"
    head_width: int = 96
    head_depth: int = 4
    head_mlp_ratio: float = 2.0
    token_mixer: str = "mlp"
    token_mlp_ratio: float = 2.0
    n_heads: int = 4
    adaln: str = "shared"
    conditioning: str = "adaln"
    time_embed_dim: int = 32
    progress_head: bool = True
    progress_weight: float = 0.1
    flow_steps: int = 10
    flow_beta_alpha: float = 1.0
    flow_beta_beta: float = 1.5
    noise_temperature: float = 0.85
    state_std_floor: float = 1e-3

    def __post_init__(self) -> None:
        self.views = _as_tuple(self.views, "views", str)
        self.cnn_widths = _as_tuple(self.cnn_widths, "cnn_widths", int)
        self.cnn_blocks = _as_tuple(self.cnn_blocks, "cnn_blocks", int)
        for name in (
            "image_size",
            "crop_size",
            "n_obs_steps",
            "chunk_size",
            "state_dim",
            "action_dim",
            "n_tasks",
            "n_keypoints",
            "view_feature_dim",
            "task_embed_dim",
            "state_hidden_dim",
            "head_width",
            "head_depth",
            "n_heads",
            "time_embed_dim",
            "flow_steps",
        ):
            _check_int(self, name, minimum=1)
        for name in ("head_mlp_ratio", "token_mlp_ratio", "flow_beta_alpha", "flow_beta_beta"):
            _check_float(self, name, positive=True)
        for name in ("progress_weight", "noise_temperature"):
            _check_float(self, name, positive=False)
        _check_float(self, "state_std_floor", positive=True)
        if not isinstance(self.progress_head, bool):
            _fail("progress_head", self.progress_head, "must be true or false")
        if self.crop_size > self.image_size:
            _fail("crop_size", self.crop_size, f"must be <= image_size={self.image_size}")
        if len(self.views) == 0 or len(set(self.views)) != len(self.views):
            _fail("views", self.views, "must be a non-empty list of distinct camera names")
        if len(self.cnn_widths) != 4:
            _fail("cnn_widths", self.cnn_widths, "needs exactly 4 stage widths")
        if len(self.cnn_blocks) != 4:
            _fail("cnn_blocks", self.cnn_blocks, "needs exactly 4 per-stage block counts")
        if any(w < 1 for w in self.cnn_widths):
            _fail("cnn_widths", self.cnn_widths, "widths must be >= 1")
        if any(b < 1 for b in self.cnn_blocks):
            _fail("cnn_blocks", self.cnn_blocks, "every stage needs >= 1 block (the FiLM layers live there)")
        if self.crop_size < 16:
            _fail("crop_size", self.crop_size, "must be >= 16 (four stride-2 stages)")
        _check_choice(self, "head", HEADS)
        _check_choice(self, "token_mixer", TOKEN_MIXERS)
        _check_choice(self, "adaln", ADALN_MODES)
        _check_choice(self, "conditioning", CONDITIONINGS)
        if self.token_mixer == "attention" and self.head_width % self.n_heads != 0:
            _fail("n_heads", self.n_heads, f"must divide head_width={self.head_width}")

    @property
    def n_views(self) -> int:
        return len(self.views)

    @property
    def cond_dim(self) -> int:
        """Size of the conditioning vector: view features and state features per obs step, plus task."""
        per_step = self.n_views * self.view_feature_dim + self.state_hidden_dim
        return self.n_obs_steps * per_step + self.task_embed_dim

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/YAML-ready dict (tuples become lists)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name.startswith("_"):
                continue
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MinervaConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`MinervaError`."""
        if not isinstance(data, dict):
            raise MinervaError(f"MinervaConfig expects a mapping, got {type(data).__name__} (pass a dict)")
        known = {f.name for f in fields(cls) if not f.name.startswith("_")}
        unknown = sorted(set(data) - known)
        if unknown:
            raise MinervaError(
                f"unknown MinervaConfig field(s) {unknown} (known fields: {', '.join(sorted(known))})"
            )
        return cls(**data)

    def to_json(self, path: str | Path | None = None) -> str:
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            Path(path).write_text(text + "\n")
        return text

    @classmethod
    def from_json(cls, text_or_path: str | Path) -> MinervaConfig:
        text = _read_maybe_path(text_or_path)
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise MinervaError(f"MinervaConfig JSON does not parse: {exc} (fix the file)") from None
        return cls.from_dict(data)

    def to_yaml(self, path: str | Path | None = None) -> str:
        import yaml

        text = yaml.safe_dump(self.to_dict(), sort_keys=False)
        if path is not None:
            Path(path).write_text(text)
        return text

    @classmethod
    def from_yaml(cls, text_or_path: str | Path) -> MinervaConfig:
        import yaml

        text = _read_maybe_path(text_or_path)
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            msg = str(exc).replace("\n", " ")
            raise MinervaError(f"MinervaConfig YAML does not parse: {msg} (fix the file)") from None
        return cls.from_dict(data)

    def replace(self, **changes: Any) -> MinervaConfig:
        """A copy with ``changes`` applied (and validated); unknown fields raise :class:`MinervaError`."""
        known = {f.name for f in fields(self) if not f.name.startswith("_")}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise MinervaError(
                f"unknown MinervaConfig field(s) {unknown} (known fields: {', '.join(sorted(known))})"
            )
        return dataclasses.replace(self, **changes)


def _fail(name: str, value: Any, why: str) -> None:
    raise MinervaError(f"MinervaConfig.{name}={value!r} {why}")


def _as_tuple(value: Any, name: str, kind: type) -> tuple:
    if isinstance(value, str) or not isinstance(value, (list, tuple)):
        _fail(name, value, f"must be a list of {kind.__name__}")
    for item in value:
        if kind is int and (isinstance(item, bool) or not isinstance(item, int)):
            _fail(name, value, "must be a list of integers")
        if kind is str and not isinstance(item, str):
            _fail(name, value, "must be a list of strings")
    return tuple(value)


def _check_int(cfg: MinervaConfig, name: str, minimum: int) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, int):
        _fail(name, value, "must be an integer")
    if value < minimum:
        _fail(name, value, f"must be >= {minimum}")


def _check_float(cfg: MinervaConfig, name: str, positive: bool) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(name, value, "must be a finite number")
    if positive and value <= 0:
        _fail(name, value, "must be > 0")
    if not positive and value < 0:
        _fail(name, value, "must be >= 0")
    setattr(cfg, name, float(value))


def _check_choice(cfg: MinervaConfig, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(cfg, name)
    if value not in choices:
        _fail(name, value, f"must be one of {', '.join(choices)}")


def _read_maybe_path(text_or_path: str | Path) -> str:
    if isinstance(text_or_path, Path):
        return text_or_path.read_text()
    text = str(text_or_path)
    if "\n" not in text and len(text) < 4096 and Path(text).is_file():
        return Path(text).read_text()
    return text
