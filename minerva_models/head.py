"""The action head: a small DiT over the chunk's H action tokens, trained by one of two objectives.

``_DiT`` maps H input tokens and a conditioning vector to H actions. Its blocks are DiT blocks in
which self-attention over the tokens can be replaced by a token-mixing MLP (MLP-Mixer style), and
the AdaLN-Zero modulation layer can be shared by all blocks (DiT-Air style, with a learned per-block
offset) or owned by each block. Two objectives share the ``loss``/``sample`` interface:

- :class:`FlowHead`: conditional flow matching. ``a_tau = tau * a + (1 - tau) * eps``, target
  ``a - eps``; tau ~ Beta(alpha, beta). Sampling integrates the velocity with Euler steps from
  ``temperature * eps`` (tau: 0 -> 1).
- :class:`L1Head`: direct regression. Learned queries in, the chunk out, one pass.

All actions here are normalised (the policy maps raw actions to [-1, 1] by the dataset's min/max).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from minerva_models.config import MinervaConfig

__all__ = ["FlowHead", "L1Head", "make_head"]


def _timestep_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """(B,) in [0, 1] -> (B, dim) sinusoidal features (periods from 1 to 1/1000 of the tau range)."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=tau.device, dtype=torch.float32) / half)
    args = tau.float()[:, None] * freqs[None] * 1000.0
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class _TokenMLP(nn.Module):
    """Mixes information across the H tokens: (B, H, W) -> (B, H, W)."""

    def __init__(self, n_tokens: int, ratio: float):
        super().__init__()
        hidden = max(1, round(n_tokens * ratio))
        self.fc1 = nn.Linear(n_tokens, hidden)
        self.fc2 = nn.Linear(hidden, n_tokens)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # weights multiply from the left, (H', H) @ (B, H, W): no transposes of the activations
        b, _, w = x.shape
        w1, w2 = self.fc1.weight, self.fc2.weight
        if torch.onnx.is_in_onnx_export():  # ONNX MatMul broadcasts; baddbmm traces into Expands per call
            h = torch.matmul(w1, x) + self.fc1.bias[:, None]  # (B, H', W)
            return torch.matmul(w2, F.silu(h)) + self.fc2.bias[:, None]
        h = torch.baddbmm(
            self.fc1.bias[None, :, None].expand(b, -1, w), w1.expand(b, -1, -1), x
        )  # (B, H', W)
        return torch.baddbmm(self.fc2.bias[None, :, None].expand(b, -1, w), w2.expand(b, -1, -1), F.silu(h))


class _SelfAttention(nn.Module):
    """Multi-head self-attention over the H tokens: (B, H, W) -> (B, H, W)."""

    def __init__(self, width: int, n_heads: int):
        super().__init__()
        self.n_heads = n_heads
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, h, w = x.shape
        q, k, v = self.qkv(x).reshape(b, h, 3, self.n_heads, w // self.n_heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(q, k, v)  # (B, heads, H, W/heads)
        return self.out(y.transpose(1, 2).reshape(b, h, w))


class _Block(nn.Module):
    """One DiT block: token mixer and channel MLP, each behind a (modulated) LayerNorm."""

    def __init__(self, cfg: MinervaConfig):
        super().__init__()
        w = cfg.head_width
        affine = cfg.conditioning == "concat"
        self.norm1 = nn.LayerNorm(w, elementwise_affine=affine)
        self.norm2 = nn.LayerNorm(w, elementwise_affine=affine)
        if cfg.token_mixer == "mlp":
            self.mixer: nn.Module = _TokenMLP(cfg.chunk_size, cfg.token_mlp_ratio)
        else:
            self.mixer = _SelfAttention(w, cfg.n_heads)
        hidden = max(1, round(w * cfg.head_mlp_ratio))
        self.mlp = nn.Sequential(nn.Linear(w, hidden), nn.SiLU(), nn.Linear(hidden, w))

    def forward(self, x: torch.Tensor, mod: tuple[torch.Tensor, ...] | None) -> torch.Tensor:
        """x (B, H, W); mod: (shift1, 1+scale1, gate1, shift2, 1+scale2, gate2), each (B, 1, W), from
        :meth:`_DiT.context` (gates are None for FiLM conditioning); None for concat conditioning."""
        if mod is None:
            x = x + self.mixer(self.norm1(x))
            return x + self.mlp(self.norm2(x))
        shift1, scale1, gate1, shift2, scale2, gate2 = mod
        h = self.mixer(torch.addcmul(shift1, F.layer_norm(x, x.shape[-1:]), scale1))
        x = x + h if gate1 is None else torch.addcmul(x, gate1, h)
        fc1, _, fc2 = self.mlp
        h = torch.addcmul(shift2, F.layer_norm(x, x.shape[-1:]), scale2)
        h = F.linear(F.silu(F.linear(h, fc1.weight, fc1.bias)), fc2.weight, fc2.bias)
        return x + h if gate2 is None else torch.addcmul(x, gate2, h)


class _DiT(nn.Module):
    """(B, H, W) tokens + (B, C) conditioning -> (B, H, action_dim)."""

    def __init__(self, cfg: MinervaConfig, cond_in: int):
        super().__init__()
        w = cfg.head_width
        self.conditioning = cfg.conditioning
        self.pos = nn.Parameter(torch.randn(cfg.chunk_size, w) * 0.02)
        self.blocks = nn.ModuleList(_Block(cfg) for _ in range(cfg.head_depth))
        n_mod = {"adaln": 6, "film": 4, "concat": 0}[cfg.conditioning]
        self.shared_mod: nn.Linear | None = None
        self.block_mods: nn.ModuleList | None = None
        self.block_offsets: nn.Parameter | None = None
        if n_mod and cfg.adaln == "shared":
            self.shared_mod = nn.Linear(cond_in, n_mod * w)
            self.block_offsets = nn.Parameter(torch.zeros(cfg.head_depth, n_mod * w))
            mods = [self.shared_mod]
        elif n_mod:
            self.block_mods = nn.ModuleList(nn.Linear(cond_in, n_mod * w) for _ in range(cfg.head_depth))
            mods = list(self.block_mods)
        else:
            self.concat_in = nn.Linear(w + cond_in, w)
            mods = []
        if n_mod:
            self.final_mod = nn.Linear(cond_in, 2 * w)
            mods.append(self.final_mod)
        for m in mods:  # AdaLN-Zero: every block starts as the identity
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)
        self.final_norm = nn.LayerNorm(w, elementwise_affine=not n_mod)
        self.out = nn.Linear(w, cfg.action_dim)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def context(self, cond: torch.Tensor) -> dict[str, object]:
        """Everything that depends only on the conditioning (B, C), computed once per chunk: the
        per-block modulations (AdaLN-Zero / FiLM) or the conditioning's share of the concat projection.
        A flow sampler reuses it across all its Euler steps."""
        if self.conditioning == "concat":
            w = self.concat_in.weight.shape[0]
            return {"concat": F.linear(cond, self.concat_in.weight[:, w:], self.concat_in.bias)[:, None, :]}
        c = F.silu(cond)
        if self.shared_mod is not None:
            shared = self.shared_mod(c)  # (B, n_mod * W), computed once for all blocks
            raw = [shared + offset for offset in self.block_offsets]
        else:
            raw = [mod(c) for mod in self.block_mods]
        blocks = []
        for r in raw:
            parts = list(r[:, None, :].chunk(6 if self.conditioning == "adaln" else 4, dim=-1))
            if self.conditioning == "adaln":
                shift1, scale1, gate1, shift2, scale2, gate2 = parts
            else:
                (shift1, scale1, shift2, scale2), gate1, gate2 = parts, None, None
            blocks.append((shift1, 1.0 + scale1, gate1, shift2, 1.0 + scale2, gate2))
        shift, scale = self.final_mod(c)[:, None, :].chunk(2, dim=-1)
        return {"blocks": blocks, "final": (shift, 1.0 + scale)}

    def run(self, tokens: torch.Tensor, ctx: dict[str, object]) -> torch.Tensor:
        """tokens (B, H, W) + :meth:`context` -> (B, H, action_dim)."""
        x = tokens + self.pos  # (B, H, W)
        if self.conditioning == "concat":
            w = self.concat_in.weight.shape[0]
            x = F.linear(x, self.concat_in.weight[:, :w]) + ctx["concat"]  # = Linear(cat[x, cond])
            for block in self.blocks:
                x = block(x, None)
            return self.out(self.final_norm(x))
        for block, mod in zip(self.blocks, ctx["blocks"], strict=True):
            x = block(x, mod)
        shift, scale = ctx["final"]
        return self.out(torch.addcmul(shift, self.final_norm(x), scale))

    def forward(self, tokens: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.run(tokens, self.context(cond))


class FlowHead(nn.Module):
    """Conditional flow matching over the normalised action chunk."""

    def __init__(self, cfg: MinervaConfig):
        super().__init__()
        self.cfg = cfg
        td = cfg.time_embed_dim
        # tau enters as a per-chunk embedding added to every token (cheap: the modulation layers keep
        # the observation-only input, so flow and L1 heads have almost the same parameter count)
        self.time_mlp = nn.Sequential(nn.Linear(td, td), nn.SiLU(), nn.Linear(td, cfg.head_width))
        self.action_in = nn.Linear(cfg.action_dim, cfg.head_width)
        self.net = _DiT(cfg, cfg.cond_dim)
        self.register_buffer(
            "_beta",
            torch.tensor([cfg.flow_beta_alpha, cfg.flow_beta_beta], dtype=torch.float32),
            persistent=False,
        )

    def velocity(self, x: torch.Tensor, tau: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x (B, H, A) at noise level tau (B,) given cond (B, C) -> velocity (B, H, A)."""
        return self._velocity(x, self._time(tau, cond.dtype), self.net.context(cond))

    def _time(self, tau: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        return self.time_mlp(_timestep_embedding(tau, self.cfg.time_embed_dim).to(dtype))  # (B, W)

    def _velocity(self, x: torch.Tensor, t: torch.Tensor, ctx: dict[str, object]) -> torch.Tensor:
        return self.net.run(self.action_in(x) + t[:, None, :], ctx)

    def sample_tau(self, n: int, device: torch.device) -> torch.Tensor:
        """(n,) noise levels from Beta(alpha, beta), kept below 1 so a_tau always carries some noise."""
        alpha, beta = self._beta.to(device).unbind()
        return torch.distributions.Beta(alpha, beta).sample((n,)) * 0.999

    def draw_loss_noise(self, b: int, device: torch.device) -> dict[str, torch.Tensor]:
        """The training noise of a batch of ``b``, from the global RNG: ``eps`` (B, H, A), then ``tau`` (B,).

        Drawn apart from :meth:`loss_terms` so that a compiled training step keeps every random draw
        in eager code (the same numbers in the same order as an uncompiled step)."""
        cfg = self.cfg
        eps = torch.randn(b, cfg.chunk_size, cfg.action_dim, device=device)
        return {"eps": eps, "tau": self.sample_tau(b, device)}

    def loss_terms(
        self, cond: torch.Tensor, actions: torch.Tensor, noise: dict[str, torch.Tensor] | None = None
    ) -> dict[str, torch.Tensor]:
        """Form a_tau from ``noise`` (:meth:`draw_loss_noise`; drawn here when None); returns prediction,
        target and the point (x_tau, tau) the velocity was evaluated at (a teacher is evaluated at the
        same point)."""
        if noise is None:
            noise = self.draw_loss_noise(actions.shape[0], actions.device)
        eps = noise["eps"].to(actions.dtype)
        tau = noise["tau"].to(actions.dtype)
        x_tau = tau[:, None, None] * actions + (1.0 - tau[:, None, None]) * eps
        return {"pred": self.velocity(x_tau, tau, cond), "target": actions - eps, "x_tau": x_tau, "tau": tau}

    def initial_noise(
        self,
        b: int,
        device: torch.device,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """``temperature * eps`` (B, H, A) float32, drawn from ``generator`` (or the global RNG) on its
        device; the starting point of :meth:`integrate`."""
        cfg = self.cfg
        temp = cfg.noise_temperature if temperature is None else float(temperature)
        noise_device = generator.device if generator is not None else device
        x = torch.randn((b, cfg.chunk_size, cfg.action_dim), generator=generator, device=noise_device)
        return x.to(device) * temp

    def sample(
        self,
        cond: torch.Tensor,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
        inpaint: Callable[[torch.Tensor, float], torch.Tensor] | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Euler-integrate from ``temperature * eps`` to a chunk (B, H, A).

        ``inpaint(x1_hat, tau) -> x1_hat'`` (optional) edits the predicted clean chunk at each step
        (RTC-style soft inpainting); the velocity is then recomputed from the edited estimate.
        ``noise`` (B, H, A), when given, is the initial ``eps`` instead of a draw from ``generator``
        (an exported graph takes it as an input: ONNX has no torch RNG).
        """
        if noise is None:
            x0 = self.initial_noise(cond.shape[0], cond.device, generator, temperature)
        else:
            temp = self.cfg.noise_temperature if temperature is None else float(temperature)
            x0 = noise.to(cond.device) * temp
        if inpaint is not None:
            return self._euler(cond, x0, inpaint)
        return self.integrate(cond, x0)

    def integrate(self, cond: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        """cond (B, C) + initial noise x0 (B, H, A) -> chunk (B, H, A): the flow_steps Euler steps, no
        random draw (the graph that ``torch.compile`` and an ONNX export take)."""
        return self._euler(cond, x0, None)

    def _euler(
        self,
        cond: torch.Tensor,
        x0: torch.Tensor,
        inpaint: Callable[[torch.Tensor, float], torch.Tensor] | None,
    ) -> torch.Tensor:
        cfg = self.cfg
        b = cond.shape[0]
        x = x0.to(cond.dtype)
        dt = 1.0 / cfg.flow_steps
        ctx = self.net.context(cond)  # the conditioning is the same at every step
        taus = torch.arange(cfg.flow_steps, device=cond.device, dtype=torch.float32) * dt
        t_all = self._time(taus, cond.dtype)  # (steps, W): the time grid is fixed
        for i in range(cfg.flow_steps):
            tau_f = i * dt
            v = self._velocity(x, t_all[i : i + 1].expand(b, -1), ctx)
            if inpaint is not None:
                x1_hat = inpaint(x + (1.0 - tau_f) * v, tau_f)
                v = (x1_hat - x) / (1.0 - tau_f)
            x = x + dt * v
        return x


class L1Head(nn.Module):
    """Direct regression: learned queries through the same DiT, one pass."""

    def __init__(self, cfg: MinervaConfig):
        super().__init__()
        self.cfg = cfg
        self.queries = nn.Parameter(torch.randn(cfg.chunk_size, cfg.head_width) * 0.02)
        self.net = _DiT(cfg, cfg.cond_dim)

    def predict(self, cond: torch.Tensor) -> torch.Tensor:
        """cond (B, C) -> normalised chunk (B, H, A)."""
        return self.net(self.queries[None].expand(cond.shape[0], -1, -1), cond)

    def draw_loss_noise(self, b: int, device: torch.device) -> dict[str, torch.Tensor]:
        """Regression draws no training noise (the same interface as :meth:`FlowHead.draw_loss_noise`)."""
        return {}

    def loss_terms(
        self, cond: torch.Tensor, actions: torch.Tensor, noise: dict[str, torch.Tensor] | None = None
    ) -> dict[str, torch.Tensor]:
        return {"pred": self.predict(cond), "target": actions}

    def initial_noise(
        self,
        b: int,
        device: torch.device,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
    ) -> None:
        """Regression starts from no noise (:meth:`integrate` ignores ``x0``)."""
        return None

    def sample(
        self,
        cond: torch.Tensor,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
        inpaint: Callable[[torch.Tensor, float], torch.Tensor] | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Same interface as :meth:`FlowHead.sample`; regression is deterministic (no noise or inpainting)."""
        return self.integrate(cond, None)

    def integrate(self, cond: torch.Tensor, x0: torch.Tensor | None = None) -> torch.Tensor:
        """Same interface as :meth:`FlowHead.integrate`: cond (B, C) -> chunk (B, H, A); ``x0`` unused."""
        return self.predict(cond)


def make_head(cfg: MinervaConfig) -> FlowHead | L1Head:
    return FlowHead(cfg) if cfg.head == "flow" else L1Head(cfg)
