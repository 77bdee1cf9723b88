"""Perception: the shared from-scratch CNN over all views, and the image preprocessing before it.

One CNN serves every view. Four stride-2 stages (a stride-2 layer, then depthwise-separable residual
blocks); every residual block is FiLM-modulated by the task embedding plus a learned view embedding,
so the shared weights know which task and which camera they look at. Spatial softmax turns the last
feature map into (x, y) keypoints, and a per-view linear layer projects them to the view feature.
The keypoint parameter count does not depend on the image size.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from minerva_models.config import MinervaConfig

__all__ = ["VisionEncoder", "crop_offsets", "preprocess_images"]

FoldedFiLM = dict[str, torch.Tensor]
"""Per-view depthwise weights with BatchNorm and one task's FiLM folded in (see
:meth:`VisionEncoder.fold_film`): ``"w_{view}_{stage}_{block}"`` (C, 1, 3, 3) and ``"b_..."`` (C,)."""


def crop_offsets(
    b: int, v: int, margin: int, generator: torch.Generator | None, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random crop offsets (rows, columns), each int64 ``(B, 1, V, 1, 1, 1)`` in ``0..margin``: one per
    (sample, view), shared across the T observation steps. Drawn from ``generator`` (or the global
    RNG) on its device, then moved to ``device``."""
    rng_dev = generator.device if generator is not None else device
    oy = torch.randint(0, margin + 1, (b, 1, v, 1, 1, 1), generator=generator, device=rng_dev).to(device)
    ox = torch.randint(0, margin + 1, (b, 1, v, 1, 1, 1), generator=generator, device=rng_dev).to(device)
    return oy, ox


def preprocess_images(
    images: torch.Tensor,
    image_size: int,
    crop_size: int,
    random_crop: bool,
    generator: torch.Generator | None,
    offsets: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """uint8 frames -> float crops in [0, 1], vectorised on the frames' device.

    ``(B, T, V, 3, H, W)`` uint8 (or float in [0, 255]) -> ``(B, T, V, 3, crop, crop)`` float32.
    Frames whose H x W differs from ``image_size`` are resized first (bilinear, antialiased). In
    training each (sample, view) gets one random crop offset, shared across its T observation steps
    (the camera does not jump between consecutive frames); otherwise the centre crop. ``offsets``
    (from :func:`crop_offsets`) gives the random crop's offsets instead of drawing them here, so that a
    compiled caller keeps every random draw outside its graph.
    """
    b, t, v, c, h, w = images.shape
    x = images
    if h != image_size or w != image_size:
        x = x.reshape(b * t * v, c, h, w).float()
        x = F.interpolate(
            x, size=(image_size, image_size), mode="bilinear", antialias=True, align_corners=False
        )
        x = x.clamp(0, 255).reshape(b, t, v, c, image_size, image_size)
    margin = image_size - crop_size
    if margin == 0:
        crop = x
    elif random_crop or offsets is not None:
        if offsets is None:
            offsets = crop_offsets(b, v, margin, generator, x.device)
        oy, ox = offsets
        ar = torch.arange(crop_size, device=x.device)
        rows = (oy + ar.view(1, 1, 1, 1, crop_size, 1)).expand(b, t, v, c, crop_size, image_size)
        crop = torch.gather(x, 4, rows)  # (B, T, V, 3, crop, W)
        cols = (ox + ar.view(1, 1, 1, 1, 1, crop_size)).expand(b, t, v, c, crop_size, crop_size)
        crop = torch.gather(crop, 5, cols)  # (B, T, V, 3, crop, crop)
    else:
        top = margin // 2
        crop = x[..., top : top + crop_size, top : top + crop_size]
    return crop.float() * (1.0 / 255.0)


def _fold_bn(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """``conv -> BatchNorm`` (eval statistics) as one conv's (weight, bias)."""
    scale = torch.rsqrt(bn.running_var + bn.eps)
    if bn.weight is not None:
        scale = scale * bn.weight
    bias = -bn.running_mean * scale
    if bn.bias is not None:
        bias = bias + bn.bias
    if conv.bias is not None:
        bias = bias + conv.bias * scale
    return conv.weight * scale.view(-1, 1, 1, 1), bias


class _FoldedBN:
    """Eval-mode fusion of ``conv -> BatchNorm`` into one conv's weight and bias, cached until the
    parameters or running statistics change (tracked by tensor identity and version counter).

    Under ``torch.compile`` the fold is traced into the graph instead (a few tiny ops per layer that
    the compiler fuses): the cache key reads data pointers, which tracing cannot."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._value: tuple[torch.Tensor, torch.Tensor] | None = None

    def __call__(self, conv: nn.Conv2d, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
        if torch.compiler.is_compiling():
            return _fold_bn(conv, bn)
        tensors = [
            t
            for t in (conv.weight, conv.bias, bn.weight, bn.bias, bn.running_mean, bn.running_var)
            if t is not None
        ]
        key = tuple((t.data_ptr(), t._version, t.dtype) for t in tensors)
        if key != self._key:
            with torch.no_grad():
                self._key, self._value = key, _fold_bn(conv, bn)
        return self._value


def _batch_norm(bn: nn.BatchNorm2d, x: torch.Tensor, update_stats: bool) -> torch.Tensor:
    """``bn(x)``; in train mode with ``update_stats=False``, normalised with the batch's statistics
    and no running statistic updated."""
    if update_stats or not bn.training:
        return bn(x)
    return F.batch_norm(x, None, None, bn.weight, bn.bias, True, 0.0, bn.eps)


def _conv(conv: nn.Conv2d, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    return F.conv2d(x, weight, bias, conv.stride, conv.padding, conv.dilation, conv.groups)


def _pointwise(
    conv: nn.Conv2d, x: torch.Tensor, weight: torch.Tensor | None = None, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """A 1x1 conv on a channels-last map as one matrix multiply, (N, H, W, C) @ (C, C'): no copies,
    and faster than the convolution path torch takes for 1x1 kernels on CPU."""
    weight = conv.weight if weight is None else weight
    bias = conv.bias if bias is None else bias
    if not x.is_contiguous(memory_format=torch.channels_last):
        return _conv(conv, x, weight, bias)
    y = F.linear(x.permute(0, 2, 3, 1), weight.reshape(weight.shape[0], -1), bias)  # (N, H, W, C')
    return y.permute(0, 3, 1, 2)  # (N, C', H, W), channels-last memory


class _FiLMResBlock(nn.Module):
    """x + pw(SiLU(FiLM(BN(dw(x))))): one depthwise-separable residual block."""

    def __init__(self, channels: int, cond_dim: int):
        super().__init__()
        self.dw = nn.Conv2d(channels, channels, 3, padding=1, groups=channels, bias=False)
        self.norm = nn.BatchNorm2d(channels, affine=False)
        self.film = nn.Linear(cond_dim, 2 * channels)
        self.pw = nn.Conv2d(channels, channels, 1)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)
        self._folded = _FoldedBN()

    def forward(
        self, x: torch.Tensor, cond: torch.Tensor, fold_bn: bool = False, update_stats: bool = True
    ) -> torch.Tensor:
        """``fold_bn``: eval-mode inference without autograd; ``update_stats``: see :class:`VisionEncoder`."""
        gamma, beta = self.film(cond).unsqueeze(-1).unsqueeze(-1).chunk(2, dim=1)  # (N, C, 1, 1) each
        if not fold_bn:
            h = torch.addcmul(beta, _batch_norm(self.norm, self.dw(x), update_stats), 1.0 + gamma)
            return x + self.pw(F.silu(h))
        # BatchNorm folded into the depthwise conv, in-place activation and residual
        h = torch.addcmul(beta, _conv(self.dw, x, *self._folded(self.dw, self.norm)), 1.0 + gamma)
        return _pointwise(self.pw, F.silu(h, inplace=True)).add_(x)


class _ConvBNAct(nn.Sequential):
    """``convs..., BatchNorm, SiLU``; with ``fold_bn`` the BatchNorm is folded into the last conv."""

    def __init__(self, *convs: nn.Conv2d):
        super().__init__(*convs, nn.BatchNorm2d(convs[-1].out_channels), nn.SiLU())
        self._folded = _FoldedBN()

    def forward(self, x: torch.Tensor, fold_bn: bool = False, update_stats: bool = True) -> torch.Tensor:
        *convs, bn, act = list(self)
        if not fold_bn:
            for conv in convs:
                x = conv(x)
            return act(_batch_norm(bn, x, update_stats))
        for conv in convs[:-1]:
            x = conv(x)
        last = convs[-1]
        weight, bias = self._folded(last, bn)
        y = _pointwise(last, x, weight, bias) if last.kernel_size == (1, 1) else _conv(last, x, weight, bias)
        return F.silu(y, inplace=True)


def _downsample(c_in: int, c_out: int) -> _ConvBNAct:
    """Stride-2 depthwise-separable conv: (N, C_in, H, W) -> (N, C_out, H/2, W/2)."""
    return _ConvBNAct(
        nn.Conv2d(c_in, c_in, 3, stride=2, padding=1, groups=c_in, bias=False),
        nn.Conv2d(c_in, c_out, 1, bias=False),
    )


class _SpatialSoftmax(nn.Module):
    """(N, C, h, w) -> (N, K, 2): expected (x, y) in [-1, 1] of K learned keypoint maps."""

    def __init__(self, channels: int, n_keypoints: int):
        super().__init__()
        self.to_maps = nn.Conv2d(channels, n_keypoints, 1)
        self.log_temperature = nn.Parameter(torch.zeros(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        maps = self.to_maps(x)
        n, k, h, w = maps.shape
        attn = torch.softmax(maps.reshape(n, k, h * w).float() / self.log_temperature.exp(), dim=-1)
        ys = torch.linspace(-1.0, 1.0, h, device=x.device)
        xs = torch.linspace(-1.0, 1.0, w, device=x.device)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        grid = torch.stack([grid_x.reshape(-1), grid_y.reshape(-1)], dim=-1)  # (h*w, 2)
        return attn @ grid  # (N, K, 2)


class VisionEncoder(nn.Module):
    """Shared CNN: ``(M, V, 3, crop, crop)`` images + ``(M, E)`` task embeddings -> ``(M, V, F)``.

    All M*V images go through the CNN as one batch; the view axis selects the view embedding (added
    to the task embedding for FiLM) and the per-view linear projection.

    ``fold_bn=True`` folds every BatchNorm into the conv before it and uses in-place activations:
    valid only in eval mode with autograd off (the policy passes it under ``torch.inference_mode``).
    ``update_stats=False`` (train mode): the BatchNorms normalise with the batch's statistics but
    leave their running statistics as they are (the policy's no-grad pass over older frames).
    The caller decides, not the module, so that a traced or compiled graph has no mode check in it.
    """

    def __init__(self, cfg: MinervaConfig):
        super().__init__()
        w0 = cfg.cnn_widths[0]
        film_dim = cfg.task_embed_dim
        self.view_embed = nn.Parameter(torch.randn(cfg.n_views, film_dim) * 0.02)
        self.stem = _ConvBNAct(nn.Conv2d(3, w0, 3, stride=2, padding=1, bias=False))
        self.downs = nn.ModuleList()
        self.stages = nn.ModuleList()
        c_prev = w0
        for i, (width, n_blocks) in enumerate(zip(cfg.cnn_widths, cfg.cnn_blocks, strict=True)):
            self.downs.append(nn.Identity() if i == 0 else _downsample(c_prev, width))
            self.stages.append(nn.ModuleList(_FiLMResBlock(width, film_dim) for _ in range(n_blocks)))
            c_prev = width
        self.keypoints = _SpatialSoftmax(c_prev, cfg.n_keypoints)
        self.proj = nn.ModuleList(nn.Linear(2 * cfg.n_keypoints, cfg.view_feature_dim) for _ in cfg.views)

    def forward(
        self, images: torch.Tensor, task_embed: torch.Tensor, fold_bn: bool = False, update_stats: bool = True
    ) -> torch.Tensor:
        """images (M, V, 3, S, S) float in [0, 1]; task_embed (M, E) -> (M, V, F)."""
        m, v = images.shape[:2]
        cond = (task_embed[:, None, :] + self.view_embed[None]).reshape(m * v, -1)  # (M*V, E)
        # channels-last: oneDNN's depthwise kernels are ~20x faster on NHWC than NCHW on CPU
        x = (images.reshape(m * v, *images.shape[2:]) * 2.0 - 1.0).contiguous(
            memory_format=torch.channels_last
        )
        x = self.stem(x, fold_bn, update_stats)
        for down, blocks in zip(self.downs, self.stages, strict=True):
            x = x if isinstance(down, nn.Identity) else down(x, fold_bn, update_stats)
            for block in blocks:
                x = block(x, cond, fold_bn, update_stats)
        kp = self.keypoints(x).reshape(m, v, -1)  # (M, V, 2K)
        return torch.stack([proj(kp[:, i]) for i, proj in enumerate(self.proj)], dim=1)  # (M, V, F)

    @torch.no_grad()
    def fold_film(self, task_embed: torch.Tensor) -> FoldedFiLM:
        """One task's FiLM folded, per view, into each residual block's depthwise conv (eval mode).

        The task is fixed for an episode, so each block's ``(1 + gamma) * BN(dw(x)) + beta`` is one
        depthwise conv with per-view weights. ``task_embed`` (E,) -> :data:`FoldedFiLM`, for
        :meth:`forward_folded`: with no FiLM, BatchNorm or broadcast left between the convs, a
        runtime keeps a whole block in its blocked conv layout (ONNX Runtime's NCHWc)."""
        folded: FoldedFiLM = {}
        for v in range(self.view_embed.shape[0]):
            cond = task_embed + self.view_embed[v]  # (E,)
            for s, blocks in enumerate(self.stages):
                for i, block in enumerate(blocks):
                    gamma, beta = block.film(cond).chunk(2)  # (C,) each
                    weight, bias = _fold_bn(block.dw, block.norm)
                    folded[f"w_{v}_{s}_{i}"] = weight * (1.0 + gamma).view(-1, 1, 1, 1)  # (C, 1, 3, 3)
                    folded[f"b_{v}_{s}_{i}"] = bias * (1.0 + gamma) + beta  # (C,)
        return folded

    def forward_folded(self, images: torch.Tensor, folded: FoldedFiLM) -> torch.Tensor:
        """:meth:`forward` in eval mode for the one task whose FiLM is ``folded`` (:meth:`fold_film`):
        images (M, V, 3, S, S) float in [0, 1] -> (M, V, F), one CNN branch per view.

        Written for export: contiguous (NCHW) maps and plain convs, which an ONNX runtime lays out
        itself (the channels-last matmul of :func:`_pointwise` would trace into transposes)."""
        feats = []
        for v, proj in enumerate(self.proj):
            x = images[:, v] * 2.0 - 1.0  # (M, 3, S, S)
            x = self.stem(x, True)
            for s, (down, blocks) in enumerate(zip(self.downs, self.stages, strict=True)):
                x = x if isinstance(down, nn.Identity) else down(x, True)
                for i, block in enumerate(blocks):
                    h = _conv(block.dw, x, folded[f"w_{v}_{s}_{i}"], folded[f"b_{v}_{s}_{i}"])
                    x = block.pw(F.silu(h)) + x
            feats.append(proj(self.keypoints(x).reshape(x.shape[0], -1)))  # (M, F)
        return torch.stack(feats, dim=1)  # (M, V, F)
