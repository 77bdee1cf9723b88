"""Execution strategies: how a chunk-predicting policy turns observations into one action per step.

Every executor has the same interface::

    ex = make_executor("temporal_ensembling", policy, seed=0)
    ex.reset(task_index)            # int, or a (B,) array for B environments stepped together
    action = ex.act(obs)            # obs: lerobot keys, "observation.images.<view>" uint8 (H, W, 3)
                                    # per view and "observation.state" (state_dim,) -> np (action_dim,)
                                    # (with a leading B axis on every entry -> (B, action_dim))

Strategies (``EXECUTORS``):

- ``temporal_ensembling``: replan every step; the executed action is the exponentially weighted
  average of every chunk's prediction for the current step, ``w_i = exp(-coeff * i)`` with ``i = 0``
  the oldest chunk. The default ``coeff=0.01`` is ACT's convention (its ``temporal_agg`` code, which
  lerobot's ``ACTTemporalEnsembler`` keeps): the oldest chunk weighs most, so a new chunk changes the
  executed action gradually. The paper's wording ("decay 0.01 per step of age") reads the other way;
  ``coeff=-0.01`` gives that reading (the newest chunk weighs most). With H = 16 the two differ by at
  most ``e^0.15``, 16%, between the extreme weights; the default stays ACT's, which capfloor's figures
  were measured with.
- ``chunking``: predict a chunk and execute its first ``horizon`` actions, then replan.
- ``bid``: BID-style selection (flow head): sample ``n_candidates`` chunks and execute the one that
  minimises backward incoherence with the chunk being executed plus its mean distance to the other
  candidates (a consensus stand-in for BID's weak-model contrast).
- ``rtc``: RTC-style soft inpainting (flow head): during the Euler integration the predicted clean
  chunk is pulled toward the not-yet-executed part of the previous chunk with RTC's exponentially
  decaying prefix weights (the Jacobian-free form: the velocity is recomputed from the edited
  estimate).

Incremental encoding (default): each step only the newest frame is encoded and the previous steps'
features are reused; ``incremental=False`` re-encodes the whole observation history every step (for
benchmarking). At reset, the history is filled with copies of the first frame and state.
Executors put the policy in ``eval()`` mode at ``reset``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from minerva_models.errors import MinervaError
from minerva_models.policy import OBS_STATE, MinervaPolicy
from minerva_models.registry import Registry

__all__ = [
    "EXECUTORS",
    "Executor",
    "TemporalEnsembler",
    "TemporalEnsemblingExecutor",
    "ChunkingExecutor",
    "BIDExecutor",
    "RTCExecutor",
    "make_executor",
    "rtc_prefix_weights",
    "SoftInpaint",
]


# what an executor calls on its policy; ``head.sample(cond, generator=, temperature=, inpaint=)`` too
_POLICY_INTERFACE = (
    "config",
    "device",
    "eval",
    "encode_frames",
    "conditioning",
    "head",
    "unnormalize_action",
)


@dataclass(frozen=True)
class SoftInpaint:
    """RTC's edit of the predicted clean chunk, ``x1_hat + weight * (target - x1_hat)``, held as data
    rather than a closure so that a runtime whose Euler loop lives inside an exported graph can feed
    ``target`` and ``weight`` to it."""

    target: torch.Tensor  # (B, H, A) normalised
    weight: torch.Tensor  # (1, H, 1)

    def __call__(self, x1_hat: torch.Tensor, tau: float) -> torch.Tensor:
        return x1_hat + self.weight * (self.target - x1_hat)


class TemporalEnsembler:
    """ACT-style online ensembling over the last ``chunk_size`` chunks (pure tensor bookkeeping).

    ``update(chunk (B, H, A))`` at every step returns the action for that step ``(B, A)``: the
    weighted mean of the predictions for this step from all chunks made in the last H steps, with
    weights ``exp(-coeff * i)``, i = 0 for the oldest chunk.
    """

    def __init__(self, chunk_size: int, coeff: float = 0.01):
        if isinstance(coeff, bool) or not isinstance(coeff, (int, float)) or not math.isfinite(coeff):
            raise MinervaError(f"temporal ensembling coeff={coeff!r} must be a finite number (0.01: ACT's)")
        self.chunk_size = chunk_size
        self.coeff = float(coeff)
        self._chunks: deque[torch.Tensor] = deque(maxlen=chunk_size)
        self._weights: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}  # (n, dtype, device) -> w, sum

    def reset(self) -> None:
        self._chunks.clear()

    def weights(self, n: int) -> torch.Tensor:
        """``(n,)`` unnormalised weights of the ``n`` chunks that cover a step, oldest first."""
        return torch.exp(-self.coeff * torch.arange(n, dtype=torch.float64))

    def update(self, chunk: torch.Tensor) -> torch.Tensor:
        self._chunks.append(chunk)
        n = len(self._chunks)
        # the chunk made `age` steps ago predicts the current step at its index `age`: the
        # anti-diagonal of (chunk, index) over the first n indices, oldest chunk first
        stacked = torch.stack(tuple(self._chunks), dim=1)[:, :, :n]  # (B, n, n, A)
        preds = stacked.flip(2).diagonal(dim1=1, dim2=2).transpose(1, 2).contiguous()  # (B, n, A)
        key = (n, preds.dtype, preds.device)
        if key not in self._weights:  # a control loop's steps reuse them
            w = self.weights(n).to(preds)
            self._weights[key] = (w[None, :, None], w.sum())
        w, total = self._weights[key]
        return (preds * w).sum(1) / total


class Executor:
    """Shared machinery: observation history, incremental encoding, obs conversion, seeding."""

    name = "base"
    needs_flow = False
    options: tuple[str, ...] = ("temperature",)
    """The inference knobs the strategy takes, under its constructor's names (``temperature`` acts
    on flow heads only)."""

    def __init__(
        self,
        policy: MinervaPolicy,
        incremental: bool = True,
        seed: int | None = None,
        temperature: float | None = None,
    ):
        # duck typing: a MinervaPolicy, or a runtime with its interface (minerva_models.onnx_policy)
        if not isinstance(policy, MinervaPolicy) and not all(hasattr(policy, m) for m in _POLICY_INTERFACE):
            raise MinervaError(f"executors need a MinervaPolicy, got {type(policy).__name__}")
        if self.needs_flow and policy.config.head != "flow":
            raise MinervaError(
                f"executor {self.name!r} samples from the flow head, but this policy has head="
                f"{policy.config.head!r} (use temporal_ensembling or chunking)"
            )
        if temperature is not None:
            if isinstance(temperature, bool) or not isinstance(temperature, (int, float)):
                raise MinervaError(f"executor temperature={temperature!r} must be a number >= 0")
            if not math.isfinite(temperature) or temperature < 0:
                raise MinervaError(f"executor temperature={temperature!r} must be a finite number >= 0")
            if policy.config.head != "flow":
                raise MinervaError(
                    f"temperature scales the flow head's initial noise; this policy has head="
                    f"{policy.config.head!r} (leave the temperature unset)"
                )
        self.policy = policy
        self.config = policy.config
        self.incremental = incremental
        self.seed = seed
        self.temperature = temperature
        self.generator: torch.Generator | None = None
        self._task: torch.Tensor | None = None
        self._frames: deque[torch.Tensor] = deque(maxlen=self.config.n_obs_steps)  # (B, V, 3, H, W)
        self._states: deque[torch.Tensor] = deque(maxlen=self.config.n_obs_steps)  # (B, sd)
        self._feats: deque[torch.Tensor | None] = deque(maxlen=self.config.n_obs_steps)  # (B, V, F)
        self._batched = False
        self.t = 0

    def reset(self, task_index: int | np.ndarray | torch.Tensor) -> None:
        """Start an episode (or B episodes) for ``task_index``."""
        self.policy.eval()
        task = torch.as_tensor(np.asarray(task_index), dtype=torch.long).reshape(-1)
        if task.numel() == 0 or task.min() < 0 or task.max() >= self.config.n_tasks:
            raise MinervaError(
                f"task index {task.tolist()} outside 0..{self.config.n_tasks - 1} (the policy's n_tasks)"
            )
        self._task = task.to(self.policy.device)
        self._frames.clear()
        self._states.clear()
        self._feats.clear()
        self.t = 0
        if self.seed is not None:
            self.generator = torch.Generator(device=self.policy.device)
            self.generator.manual_seed(self.seed)
        self._reset_strategy()

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        """One control step: observation -> action ``(action_dim,)`` (or ``(B, action_dim)``)."""
        if self._task is None:
            raise MinervaError("executor.act called before reset (call reset(task_index) at episode start)")
        with torch.inference_mode():
            self._push(obs)
            action = self._step()
        self.t += 1
        out = action.float().cpu().numpy()
        return out if self._batched else out[0]

    def _reset_strategy(self) -> None:
        pass

    def _step(self) -> torch.Tensor:
        raise NotImplementedError

    def _push(self, obs: dict[str, Any]) -> None:
        cfg = self.config
        dev = self.policy.device
        views = []
        for view in cfg.views:
            key = f"observation.images.{view}"
            if key not in obs:
                raise MinervaError(f"observation has no {key!r} (keys: {sorted(obs)})")
            img = np.asarray(obs[key])
            views.append(img[None] if img.ndim == 3 else img)
        if all(v.shape == views[0].shape for v in views):  # one copy: stack, then the layout
            frame = torch.from_numpy(np.stack(views, axis=1))  # (B, V, ...)
            if frame.shape[-1] == 3:  # (B, V, H, W, 3) -> (B, V, 3, H, W)
                frame = frame.permute(0, 1, 4, 2, 3)
            frame = frame.contiguous().to(dev)
        else:  # views in different layouts
            imgs = [torch.from_numpy(v) for v in views]
            imgs = [v.permute(0, 3, 1, 2) if v.shape[-1] == 3 else v for v in imgs]
            frame = torch.stack(imgs, dim=1).to(dev)  # (B, V, 3, H, W)
        if OBS_STATE not in obs:
            raise MinervaError(f"observation has no {OBS_STATE!r} (keys: {sorted(obs)})")
        state = torch.as_tensor(np.asarray(obs[OBS_STATE], dtype=np.float32)).to(dev)
        self._batched = state.ndim == 2
        state = state.reshape(frame.shape[0], cfg.state_dim)
        if self._task.numel() == 1 and frame.shape[0] > 1:
            self._task = self._task.expand(frame.shape[0])
        first = len(self._frames) == 0
        for _ in range(cfg.n_obs_steps if first else 1):
            self._frames.append(frame)
            self._states.append(state)
            self._feats.append(None)

    def _observation(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(features (B, T, V, F), states (B, T, sd)) for the current history."""
        if self.incremental:
            missing = [i for i, f in enumerate(self._feats) if f is None]
            if missing:
                if len(missing) == 1:  # a control loop's step: the newest frame, no copy
                    frames = self._frames[missing[0]].unsqueeze(1)  # (B, 1, V, 3, H, W)
                else:
                    frames = torch.stack([self._frames[i] for i in missing], dim=1)  # (B, m, V, 3, H, W)
                if len(missing) == len(self._frames) and all(
                    self._frames[i] is self._frames[0] for i in missing
                ):
                    # reset padding: one frame repeated, encode it once
                    enc = self.policy.encode_frames(frames[:, :1], self._task)
                    enc = enc.expand(-1, len(missing), -1, -1)
                else:
                    enc = self.policy.encode_frames(frames, self._task)  # (B, m, V, F)
                for j, i in enumerate(missing):
                    self._feats[i] = enc[:, j]
            feats = torch.stack(list(self._feats), dim=1)
        else:
            feats = self.policy.encode_frames(torch.stack(list(self._frames), dim=1), self._task)
        return feats, torch.stack(list(self._states), dim=1)

    def _predict_normalized(self, inpaint: Any = None) -> torch.Tensor:
        """Normalised chunk (B, H, A) for the current history."""
        feats, states = self._observation()
        cond = self.policy.conditioning(feats, states, self._task)
        return self.policy.head.sample(
            cond, generator=self.generator, temperature=self.temperature, inpaint=inpaint
        )

    def _predict(self) -> torch.Tensor:
        return self.policy.unnormalize_action(self._predict_normalized())


class TemporalEnsemblingExecutor(Executor):
    """Replan every step and average overlapping predictions (ACT temporal ensembling)."""

    name = "temporal_ensembling"
    options = ("coeff", "temperature")

    def __init__(self, policy: MinervaPolicy, coeff: float = 0.01, **kwargs: Any):
        super().__init__(policy, **kwargs)
        self.ensembler = TemporalEnsembler(policy.config.chunk_size, coeff)

    def _reset_strategy(self) -> None:
        self.ensembler.reset()

    def _step(self) -> torch.Tensor:
        return self.ensembler.update(self._predict())


class _HorizonExecutor(Executor):
    """Replans every ``horizon`` steps and executes the current plan in between."""

    def __init__(self, policy: MinervaPolicy, horizon: int = 1, **kwargs: Any):
        super().__init__(policy, **kwargs)
        if (
            isinstance(horizon, bool)
            or not isinstance(horizon, int)
            or not 1 <= horizon <= policy.config.chunk_size
        ):
            raise MinervaError(
                f"executor horizon={horizon!r} must be an integer in 1..chunk_size={policy.config.chunk_size}"
            )
        self.horizon = horizon
        self._plan: torch.Tensor | None = None  # normalised (B, H, A)
        self._since = 0  # steps executed from the current plan

    def _reset_strategy(self) -> None:
        self._plan = None
        self._since = 0

    def _step(self) -> torch.Tensor:
        if self._plan is None or self._since >= self.horizon:
            self._plan = self._replan()
            self._since = 0
        action = self._plan[:, self._since]
        self._since += 1
        return self.policy.unnormalize_action(action)

    def _replan(self) -> torch.Tensor:
        return self._predict_normalized()


class ChunkingExecutor(_HorizonExecutor):
    """Plain chunking: execute the first ``horizon`` actions of each chunk, then replan."""

    name = "chunking"
    options = ("horizon", "temperature")


class BIDExecutor(_HorizonExecutor):
    """BID-style candidate selection (see the module docstring)."""

    name = "bid"
    options = ("horizon", "n_candidates", "temperature")
    needs_flow = True

    def __init__(self, policy: MinervaPolicy, n_candidates: int = 16, decay: float = 0.5, **kwargs: Any):
        super().__init__(policy, **kwargs)
        if isinstance(n_candidates, bool) or not isinstance(n_candidates, int) or n_candidates < 1:
            raise MinervaError(f"bid n_candidates={n_candidates!r} must be a positive integer")
        self.n_candidates = n_candidates
        self.decay = float(decay)

    def _replan(self) -> torch.Tensor:
        feats, states = self._observation()
        cond = self.policy.conditioning(feats, states, self._task)  # (B, C)
        b, n = cond.shape[0], self.n_candidates
        cands = self.policy.head.sample(
            cond.repeat_interleave(n, dim=0), generator=self.generator, temperature=self.temperature
        ).reshape(b, n, *self._plan_shape())  # (B, N, H, A)
        flat = cands.flatten(2)
        # forward: mean squared distance to the other candidates (low = near the mode)
        forward = torch.cdist(flat, flat).pow(2).sum(-1) / max(n - 1, 1)  # (B, N)
        score = forward / flat.shape[-1]
        if self._plan is not None:
            h = self.config.chunk_size
            overlap = h - self._since
            prev = self._plan[:, self._since :]  # (B, overlap, A): the rest of the old plan
            w = self.decay ** torch.arange(overlap, device=cands.device, dtype=cands.dtype)
            backward = ((cands[:, :, :overlap] - prev[:, None]).pow(2).mean(-1) * w).sum(-1) / w.sum()
            score = score + backward
        best = score.argmin(dim=1)  # (B,)
        return cands[torch.arange(b, device=cands.device), best]

    def _plan_shape(self) -> tuple[int, int]:
        return self.config.chunk_size, self.config.action_dim


def rtc_prefix_weights(chunk_size: int, horizon: int, delay: int = 0) -> torch.Tensor:
    """RTC's soft-mask weights over the H positions of the new chunk (Black et al., 2025, eq. 5).

    1 for the first ``delay`` positions (actions executed while inferring), exponentially decaying
    over the rest of the overlap with the previous chunk (positions < H - horizon), 0 after.
    """
    h, s, d = chunk_size, horizon, delay
    w = torch.zeros(h)
    for i in range(h):
        if i < d:
            w[i] = 1.0
        elif i < h - s:
            c = (h - s - i) / (h - s - d + 1)
            w[i] = c * (math.exp(c) - 1.0) / (math.e - 1.0)
    return w


class RTCExecutor(_HorizonExecutor):
    """RTC-style soft inpainting toward the previous chunk (see the module docstring)."""

    name = "rtc"
    options = ("horizon", "temperature")
    needs_flow = True

    def __init__(self, policy: MinervaPolicy, delay: int = 0, guidance: float = 1.0, **kwargs: Any):
        super().__init__(policy, **kwargs)
        if isinstance(delay, bool) or not isinstance(delay, int) or not 0 <= delay < self.horizon + 1:
            raise MinervaError(f"rtc delay={delay!r} must be an integer in 0..horizon={self.horizon}")
        if not 0.0 <= float(guidance) <= 1.0:
            raise MinervaError(f"rtc guidance={guidance!r} must be in [0, 1]")
        self.delay = delay
        self.guidance = float(guidance)

    def _replan(self) -> torch.Tensor:
        if self._plan is None:
            return self._predict_normalized()
        h = self.config.chunk_size
        prev = self._plan[:, self._since :]  # (B, H - since, A)
        target = torch.cat([prev, prev[:, -1:].expand(-1, h - prev.shape[1], -1)], dim=1)  # (B, H, A)
        w = rtc_prefix_weights(h, self.horizon, self.delay).to(target)
        w = (w * (torch.arange(h, device=target.device) < prev.shape[1])).mul(self.guidance)[None, :, None]
        return self._predict_normalized(inpaint=SoftInpaint(target, w))


EXECUTORS: Registry[type[Executor]] = Registry("executor")
"""The strategies by name; ``EXECUTORS.register(name, cls)`` adds your own (an :class:`Executor`
subclass declaring its ``options``)."""
for _cls in (TemporalEnsemblingExecutor, ChunkingExecutor, BIDExecutor, RTCExecutor):
    EXECUTORS.register(_cls.name, _cls)


def make_executor(name: str, policy: MinervaPolicy, **kwargs: Any) -> Executor:
    """Build an execution strategy by name (``EXECUTORS``); kwargs go to its constructor
    (``horizon`` for chunking/bid/rtc, ``coeff`` for temporal ensembling, ``seed``, ``temperature``,
    ``incremental`` for all)."""
    cls = EXECUTORS.get(name)
    try:
        return cls(policy, **kwargs)
    except TypeError as exc:
        raise MinervaError(f"executor {name!r}: {exc} (see minerva_models.executors)") from None
