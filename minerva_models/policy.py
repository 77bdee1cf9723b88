"""``MinervaPolicy``: encoder + state MLP + task embedding + action head, with normalisation inside.

Batch layout (lerobot keys; see :meth:`MinervaPolicy.compute_loss`)::

    "observation.images": uint8 (B, T, V, 3, H, W)   T = n_obs_steps, V in config.views order
    "observation.state":  float (B, T, state_dim)     raw; the policy standardises it
    "action":             float (B, chunk_size, action_dim) raw; mapped to [-1, 1] by min/max
    "action_is_pad":      bool  (B, chunk_size)       padded steps are masked out of every loss
    "task_index":         long  (B,)
    "progress":           float (B,) in [0, 1]        optional, trains the progress head
    "loss_weight":        float (B,)                  optional per-sample loss weight

Cropping and the /255 scaling happen here, on the images' device: random crop in ``train()``,
centre crop in ``eval()``. Images at another H x W than ``config.image_size`` are resized first.

Incremental encoding: :meth:`encode_frames` turns frames into per-view features; a control loop
encodes only the newest frame each step and passes the cached history to
:meth:`predict_chunk_from_features` (see :mod:`minerva_models.executors`).

Parameter convention (:func:`count_parameters`): ``total`` counts the inference parameters, i.e.
everything except the training-only progress head; buffers (normalisation stats, BatchNorm running
statistics) are not parameters. ``vision`` is the CNN with its FiLM layers, view embedding,
keypoints and per-view projections; ``head`` is the action head (modulation, time embedding and
token/channel MLPs); ``conditioning`` is the state MLP plus the task embedding table.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from minerva_models.config import MinervaConfig
from minerva_models.encoder import VisionEncoder, crop_offsets, preprocess_images
from minerva_models.errors import MinervaError
from minerva_models.head import FlowHead, make_head

__all__ = ["MinervaPolicy", "count_parameters", "OBS_IMAGES", "OBS_STATE", "ACTION"]

OBS_IMAGES = "observation.images"
OBS_STATE = "observation.state"
ACTION = "action"

_PROGRESS_PARAM_LIMIT = 9000


@contextlib.contextmanager
def _seeded(seed: int | None) -> Iterator[None]:
    if seed is None:
        yield
        return
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        yield


def _progress_hidden(cond_dim: int) -> int:
    """Widest hidden layer (<= 32) that keeps the progress head under 9k parameters."""
    return max(1, min(32, (_PROGRESS_PARAM_LIMIT - 1) // (cond_dim + 2) - 1))


class MinervaPolicy(nn.Module):
    """One MINERVA policy.

    Args:
        config: the architecture and objective.
        seed: when given, parameters are initialised from this seed without touching the global RNG
            (same seed, same weights); otherwise from the global torch RNG.

    Attributes:
        history_grad: whether the training loss backpropagates into the encoder through the older
            observation frames too (default True). False encodes the older frames without autograd,
            in a pass of their own, which halves the encoder's backward at ``n_obs_steps=2``; their
            features still condition the head. Measured at 64 px: 1.3-1.7x the samples/s
            (``benchmarks/train_throughput.py``), but 8 points lower closed-loop success
            (``benchmarks/train_loss_band.py``). A training option, not part of the
            architecture: it is not saved with the weights.
        fold_batchnorm: whether eval-mode inference under ``torch.inference_mode`` folds every
            BatchNorm into the conv before it (default True, what the executors and ``capfloor bench``
            run). False runs the BatchNorms as separate ops: the same function, rounded differently,
            which is the float-noise baseline that ``benchmarks/onnx_rollouts.py`` compares the ONNX
            runtime's rollouts against.
    """

    history_grad: bool = True
    fold_batchnorm: bool = True

    def __init__(self, config: MinervaConfig, seed: int | None = None):
        super().__init__()
        if not isinstance(config, MinervaConfig):
            raise MinervaError(
                f"MinervaPolicy needs a MinervaConfig, got {type(config).__name__} (use get_preset(...))"
            )
        self.config = config
        cfg = config
        with _seeded(seed):
            self.task_embed = nn.Embedding(cfg.n_tasks, cfg.task_embed_dim)
            self.encoder = VisionEncoder(cfg)
            s = cfg.state_hidden_dim
            self.state_mlp = nn.Sequential(nn.Linear(cfg.state_dim, s), nn.SiLU(), nn.Linear(s, s))
            self.head = make_head(cfg)
            self.progress: nn.Module | None = None
            if cfg.progress_head:
                ph = _progress_hidden(cfg.cond_dim)
                self.progress = nn.Sequential(nn.Linear(cfg.cond_dim, ph), nn.SiLU(), nn.Linear(ph, 1))
        self.register_buffer("state_mean", torch.zeros(cfg.state_dim))
        self.register_buffer("state_std", torch.ones(cfg.state_dim))
        self.register_buffer("action_min", -torch.ones(cfg.action_dim))
        self.register_buffer("action_max", torch.ones(cfg.action_dim))

    @property
    def device(self) -> torch.device:
        return self.state_mean.device

    @property
    def compiled(self) -> bool:
        """Whether :meth:`compile_hot_paths` was called."""
        return self.__dict__.get("_compiled", False)

    def compile_hot_paths(self, **compile_options: Any) -> MinervaPolicy:
        """Compile the training loss, the frame encoder and the chunk sampler with ``torch.compile``;
        returns self. ``compile_options`` go to ``torch.compile`` (default ``dynamic=False``: the
        batch shapes of a training run and of a control loop are fixed).

        Only the tensor cores are compiled (``_loss_core``, ``_encode_frames_core``, ``_chunk_core``
        and the head's ``integrate``, which the executors reach through ``head.sample``): input checks
        and every random draw stay in eager code, so a compiled policy draws the same random numbers
        as an eager one, and the module tree, the state-dict keys and checkpoints are unchanged. Each
        path compiles at its first call, and again when a shape or the train/eval mode changes. A
        compiled policy cannot be pickled or deep-copied: compile the copy instead.
        """
        if self.compiled:
            return self
        options = {"dynamic": False, **compile_options}
        # instance attributes shadow the methods; nn.Module stores plain callables in __dict__
        self._loss_core = torch.compile(self._loss_core, **options)
        self._encode_frames_core = torch.compile(self._encode_frames_core, **options)
        self._chunk_core = torch.compile(self._chunk_core, **options)
        self.head.integrate = torch.compile(self.head.integrate, **options)
        self._compiled = True
        return self

    def set_normalization(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """Store dataset statistics: ``{"observation.state": {"mean", "std"}, "action": {"min", "max"}}``.

        Either key may be missing (that part stays the identity); other keys are ignored.
        """
        cfg = self.config
        if OBS_STATE in stats:
            st = stats[OBS_STATE]
            self.state_mean.copy_(_stat_vector(st, "mean", cfg.state_dim, OBS_STATE))
            self.state_std.copy_(_stat_vector(st, "std", cfg.state_dim, OBS_STATE))
        if ACTION in stats:
            st = stats[ACTION]
            lo = _stat_vector(st, "min", cfg.action_dim, ACTION)
            hi = _stat_vector(st, "max", cfg.action_dim, ACTION)
            if bool((hi < lo).any()):
                raise MinervaError(
                    "action stats have max < min (pass the dataset's per-dimension min and max)"
                )
            self.action_min.copy_(lo)
            self.action_max.copy_(hi)

    def get_normalization(self) -> dict[str, dict[str, list[float]]]:
        """The stored statistics, in :meth:`set_normalization`'s format (plain lists)."""
        return {
            OBS_STATE: {"mean": self.state_mean.tolist(), "std": self.state_std.tolist()},
            ACTION: {"min": self.action_min.tolist(), "max": self.action_max.tolist()},
        }

    def normalize_state(self, state: torch.Tensor) -> torch.Tensor:
        return (state - self.state_mean) / self.state_std.clamp_min(self.config.state_std_floor)

    def normalize_action(self, action: torch.Tensor) -> torch.Tensor:
        span = (self.action_max - self.action_min).clamp_min(1e-6)
        return 2.0 * (action - self.action_min) / span - 1.0

    def unnormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        span = (self.action_max - self.action_min).clamp_min(1e-6)
        return (action.float() + 1.0) * 0.5 * span + self.action_min

    def encode_frames(
        self, images: torch.Tensor, task_index: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """uint8 frames ``(B, T, V, 3, H, W)`` -> per-view features ``(B, T, V, view_feature_dim)``.

        T may be any number of steps (1 for the newest frame of an incremental control loop).
        """
        images = self._check_images(images)
        task = self._task_tensor(task_index, images.shape[0])
        offsets = self._draw_crop_offsets(images.shape[0], generator)
        return self._encode_frames_core(images, task, offsets, self._fold_bn())

    def _encode_frames_core(
        self,
        images: torch.Tensor,
        task: torch.Tensor,
        offsets: tuple[torch.Tensor, torch.Tensor] | None,
        fold_bn: bool,
    ) -> torch.Tensor:
        """Checked frames (B, T, V, 3, H, W) + task (B,) -> (B, T, V, F): no checks, no random draws
        (what :meth:`compile_hot_paths` compiles)."""
        cfg = self.config
        crops = preprocess_images(images, cfg.image_size, cfg.crop_size, False, None, offsets)
        return self._encode_crops(crops, task, fold_bn)

    def conditioning(
        self, features: torch.Tensor, state: torch.Tensor, task_index: torch.Tensor
    ) -> torch.Tensor:
        """features (B, T, V, F) + raw state (B, T, state_dim) + task (B,) -> cond (B, cond_dim)."""
        cfg = self.config
        b, t = features.shape[:2]
        if t != cfg.n_obs_steps or state.shape[1] != cfg.n_obs_steps:
            raise MinervaError(
                f"got {t} feature steps and {state.shape[1]} state steps, config.n_obs_steps="
                f"{cfg.n_obs_steps} (pass exactly n_obs_steps observation steps)"
            )
        return self._conditioning(features, state, self._task_tensor(task_index, b))

    def _conditioning(self, features: torch.Tensor, state: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """:meth:`conditioning` of a checked task (B,) long tensor on the policy's device."""
        s = self.state_mlp(self.normalize_state(state.to(self.state_mean.dtype)))  # (B, T, S)
        per_step = torch.cat([features.flatten(2), s.to(features.dtype)], dim=-1)  # (B, T, V*F + S)
        task_e = self.task_embed(task)
        return torch.cat([per_step.flatten(1), task_e.to(per_step.dtype)], dim=-1)  # (B, cond_dim)

    @torch.no_grad()
    def predict_chunk_from_features(
        self,
        features: torch.Tensor,
        state: torch.Tensor,
        task_index: torch.Tensor,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """Cached features (B, T, V, F) + raw state (B, T, sd) -> raw action chunk (B, H, action_dim)."""
        state = torch.as_tensor(state, dtype=torch.float32, device=self.device)
        task = self._task_tensor(task_index, features.shape[0])
        x0 = self.head.initial_noise(features.shape[0], self.device, generator, temperature)
        return self._chunk_core(features, state, task, x0)

    def _chunk_core(
        self, features: torch.Tensor, state: torch.Tensor, task: torch.Tensor, x0: torch.Tensor | None
    ) -> torch.Tensor:
        """features (B, T, V, F) + float state (B, T, sd) + checked task (B,) + the head's initial noise
        -> raw chunk (B, H, A): no checks, no random draws (what :meth:`compile_hot_paths` compiles)."""
        cond = self._conditioning(features, state, task)
        return self.unnormalize_action(self.head.integrate(cond, x0))

    @torch.no_grad()
    def predict_chunk(
        self,
        images: torch.Tensor,
        state: torch.Tensor,
        task_index: torch.Tensor,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """uint8 frames (B, T, V, 3, H, W) at any H, W + raw state (B, T, sd) + task (B,) -> raw chunk.

        Uses the current mode's crop (call ``eval()`` first for deployment; under
        ``torch.inference_mode()`` the encoder also folds its BatchNorms into the convs, as the
        executors do). ``temperature`` scales the flow head's initial noise (None:
        ``config.noise_temperature``; 0: deterministic).
        """
        features = self.encode_frames(images, task_index)
        return self.predict_chunk_from_features(features, state, task_index, generator, temperature)

    def forward(self, batch: Mapping[str, torch.Tensor]) -> dict[str, Any]:
        return self.compute_loss(batch)

    def compute_loss(
        self,
        batch: Mapping[str, torch.Tensor],
        teacher: MinervaPolicy | None = None,
        distill_weight: float = 1.0,
    ) -> dict[str, Any]:
        """Training loss for one batch (see the module docstring for its keys); the batch is not modified.

        Returns ``{"loss": tensor, "action_loss": float, "distill_loss": float, "progress_loss": float}``.
        With a ``teacher`` (frozen; call ``teacher.eval()`` once and keep it out of the optimiser):
        a flow student regresses the teacher's velocity at the same ``(a_tau, tau)`` and observation
        (``distill_weight * ||v_s - v_t||^2``); an L1 student gets the teacher's predicted chunk as a
        second L1 target. Per-sample losses are averaged over non-padded steps, multiplied by
        ``loss_weight`` and averaged over the batch.
        """
        cfg = self.config
        for key in (OBS_IMAGES, OBS_STATE, ACTION, "task_index"):
            if key not in batch:
                raise MinervaError(f"batch has no {key!r} (keys: {sorted(batch)}; see MinervaPolicy docs)")
        images = self._check_images(batch[OBS_IMAGES])
        state = batch[OBS_STATE].to(self.device, torch.float32)
        actions = batch[ACTION].to(self.device, torch.float32)
        b = images.shape[0]
        if actions.shape != (b, cfg.chunk_size, cfg.action_dim):
            raise MinervaError(
                f"batch action has shape {tuple(actions.shape)}, expected ({b}, {cfg.chunk_size}, "
                f"{cfg.action_dim}) (chunk_size x action_dim of the config)"
            )
        if state.shape != (b, cfg.n_obs_steps, cfg.state_dim):
            raise MinervaError(
                f"batch observation.state has shape {tuple(state.shape)}, expected ({b}, "
                f"{cfg.n_obs_steps}, {cfg.state_dim})"
            )
        task = self._task_tensor(batch["task_index"], b)
        valid = torch.ones(b, cfg.chunk_size, device=self.device)
        if batch.get("action_is_pad") is not None:
            valid = (~batch["action_is_pad"].to(self.device, torch.bool)).float()
        weight = torch.ones(b, device=self.device)
        if batch.get("loss_weight") is not None:
            weight = batch["loss_weight"].to(self.device, torch.float32).reshape(b)
        progress = None
        if self.progress is not None and batch.get("progress") is not None:
            progress = batch["progress"].to(self.device, torch.float32).reshape(b)
        same_norm = True
        if teacher is not None:
            same_norm = self._check_teacher(teacher)
        # every random draw of the step, in a fixed order (crop offsets, the head's noise, a flow
        # teacher's initial noise), happens here in eager code: a compiled core then sees the same
        # numbers as the eager one
        noise = {
            "offsets": self._draw_crop_offsets(b, None),
            "head": self.head.draw_loss_noise(b, self.device),
        }
        if teacher is not None and cfg.head == "l1":
            noise["teacher_x0"] = teacher.head.initial_noise(b, self.device)
        inputs = {
            "images": images,
            "state": state,
            "actions": actions,
            "task": task,
            "valid": valid,
            "weight": weight,
            "progress": progress,
        }
        losses = self._loss_core(inputs, noise, teacher, same_norm, float(distill_weight))
        return {
            "loss": losses["loss"],
            "action_loss": float(losses["action_loss"].detach()),
            "distill_loss": float(losses["distill_loss"].detach()),
            "progress_loss": float(losses["progress_loss"].detach()),
        }

    def _loss_core(
        self,
        inputs: dict[str, torch.Tensor | None],
        noise: dict[str, Any],
        teacher: MinervaPolicy | None,
        teacher_same_norm: bool,
        distill_weight: float,
    ) -> dict[str, torch.Tensor]:
        """The loss of checked batch tensors and pre-drawn noise (see :meth:`compute_loss`), as tensors:
        no checks, no random draws, no host syncs (what :meth:`compile_hot_paths` compiles)."""
        cfg = self.config
        images, state, task = inputs["images"], inputs["state"], inputs["task"]
        valid, weight = inputs["valid"], inputs["weight"]
        crops = preprocess_images(images, cfg.image_size, cfg.crop_size, False, None, noise["offsets"])
        features = self._encode_crops_for_loss(crops, task)
        cond = self._conditioning(features, state, task)
        target_actions = self.normalize_action(inputs["actions"])
        terms = self.head.loss_terms(cond, target_actions, noise["head"])
        pred = terms["pred"].float()
        if cfg.head == "flow":
            err = (pred - terms["target"].float()).pow(2)
        else:
            err = (pred - terms["target"].float()).abs()
        action_loss = _masked_mean(err, valid, weight)
        loss = action_loss

        distill_loss = torch.zeros((), device=self.device)
        if teacher is not None:
            distill_loss = self._distill(
                teacher, teacher_same_norm, images, crops, state, task, terms, pred, valid, weight, noise
            )
            loss = loss + distill_weight * distill_loss

        progress_loss = torch.zeros((), device=self.device)
        if inputs["progress"] is not None:
            p = torch.sigmoid(self.progress(cond).float()).squeeze(-1)
            progress_loss = F.mse_loss(p, inputs["progress"])
            loss = loss + cfg.progress_weight * progress_loss
        return {
            "loss": loss,
            "action_loss": action_loss,
            "distill_loss": distill_loss,
            "progress_loss": progress_loss,
        }

    def _check_teacher(self, teacher: MinervaPolicy) -> bool:
        """Refuse a teacher that cannot be distilled from; returns whether its action normalisation
        equals the student's."""
        cfg, tcfg = self.config, teacher.config
        for name in ("views", "n_obs_steps", "chunk_size", "state_dim", "action_dim"):
            if getattr(cfg, name) != getattr(tcfg, name):
                raise MinervaError(
                    f"teacher {name}={getattr(tcfg, name)!r} differs from the student's "
                    f"{getattr(cfg, name)!r} (distil from a teacher trained on the same data layout)"
                )
        same_norm = bool(
            torch.equal(teacher.action_min, self.action_min)
            and torch.equal(teacher.action_max, self.action_max)
        )
        if cfg.head == "flow":
            if not isinstance(teacher.head, FlowHead):
                raise MinervaError(
                    "velocity distillation needs a flow teacher, got head='l1' (use a flow teacher, or "
                    "an l1 student)"
                )
            if not same_norm:
                raise MinervaError(
                    "teacher and student action normalisation differ (velocity distillation compares "
                    "normalised velocities; set the student's stats from the same dataset)"
                )
        return same_norm

    def _distill(
        self,
        teacher: MinervaPolicy,
        same_norm: bool,
        images: torch.Tensor,
        crops: torch.Tensor,
        state: torch.Tensor,
        task: torch.Tensor,
        terms: dict[str, torch.Tensor],
        pred: torch.Tensor,
        valid: torch.Tensor,
        weight: torch.Tensor,
        noise: dict[str, Any],
    ) -> torch.Tensor:
        cfg, tcfg = self.config, teacher.config
        with torch.no_grad():
            if (tcfg.image_size, tcfg.crop_size) == (cfg.image_size, cfg.crop_size):
                t_crops = crops  # the same view of the observation the student saw
            else:
                t_crops = preprocess_images(images, tcfg.image_size, tcfg.crop_size, False, None)
            t_feats = teacher._encode_crops_for_loss(t_crops, task)  # as it would encode them in training
            t_cond = teacher._conditioning(t_feats, state, task)
            if cfg.head == "flow":
                t_target = teacher.head.velocity(terms["x_tau"], terms["tau"], t_cond).float()
            else:
                t_chunk = teacher.head.integrate(t_cond, noise.get("teacher_x0"))
                if not same_norm:  # re-express the teacher's chunk in the student's normalised units
                    t_chunk = self.normalize_action(teacher.unnormalize_action(t_chunk))
                t_target = t_chunk.float()
        if cfg.head == "flow":
            err = (pred - t_target).pow(2)
        else:
            err = (pred - t_target).abs()
        return _masked_mean(err, valid, weight)

    def _encode_crops_for_loss(self, crops: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """(B, T, V, 3, S, S) crops -> (B, T, V, F) in train mode; unless :attr:`history_grad`, the
        older T - 1 frames are encoded without autograd, in a pass of their own whose BatchNorms
        normalise with its batch statistics and leave the running statistics to the newest frames."""
        if self.history_grad or crops.shape[1] == 1:
            return self._encode_crops(crops, task)
        with torch.no_grad():
            older = self._encode_crops(crops[:, :-1], task, update_stats=False)
        return torch.cat([older, self._encode_crops(crops[:, -1:], task)], dim=1)

    def _encode_crops(
        self, crops: torch.Tensor, task: torch.Tensor, fold_bn: bool = False, update_stats: bool = True
    ) -> torch.Tensor:
        """(B, T, V, 3, S, S) float crops -> (B, T, V, F)."""
        b, t = crops.shape[:2]
        task_e = self.task_embed(task)  # (B, E)
        task_e = task_e[:, None, :].expand(b, t, -1).reshape(b * t, -1)
        images = crops.reshape(b * t, *crops.shape[2:])
        feats = self.encoder(images, task_e, fold_bn, update_stats)  # (B*T, V, F)
        return feats.reshape(b, t, *feats.shape[1:])

    def _fold_bn(self) -> bool:
        """Fold BatchNorms into the convs: eval mode under ``torch.inference_mode`` (executors, bench),
        where no statistic updates and no gradients can be missed."""
        return self.fold_batchnorm and not self.training and torch.is_inference_mode_enabled()

    def _draw_crop_offsets(
        self, b: int, generator: torch.Generator | None
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The random crop's offsets in train mode (see :func:`crop_offsets`); None (centre crop) in eval."""
        margin = self.config.image_size - self.config.crop_size
        if not self.training or margin == 0:
            return None
        return crop_offsets(b, self.config.n_views, margin, generator, self.device)

    def _check_images(self, images: torch.Tensor) -> torch.Tensor:
        images = torch.as_tensor(images)
        if images.ndim != 6 or images.shape[2] != self.config.n_views or images.shape[3] != 3:
            raise MinervaError(
                f"images have shape {tuple(images.shape)}, expected (B, T, {self.config.n_views}, 3, H, W) "
                f"uint8 with views in the order {list(self.config.views)}"
            )
        return images.to(self.device)

    def _task_tensor(self, task_index: Any, b: int) -> torch.Tensor:
        task = torch.as_tensor(task_index, dtype=torch.long)
        if task.ndim == 0:
            task = task.expand(b)
        if (  # a traced graph (torch.export, torch.compile) cannot branch on values: checked by the caller
            task.device.type == "cpu"
            and not torch.compiler.is_compiling()
            and task.numel()
            and (task.min() < 0 or task.max() >= self.config.n_tasks)
        ):
            raise MinervaError(
                f"task index {task.tolist()} outside 0..{self.config.n_tasks - 1} (config.n_tasks="
                f"{self.config.n_tasks}; rebuild with n_tasks covering every task id)"
            )
        return task.to(self.device)


def _masked_mean(err: torch.Tensor, valid: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """err (B, H, A), valid (B, H), weight (B,) -> weighted mean over samples of the masked mean."""
    per_step = err.mean(-1)  # (B, H)
    per_sample = (per_step * valid).sum(1) / valid.sum(1).clamp_min(1.0)
    return (weight * per_sample).mean()


def _stat_vector(stats: Mapping[str, Any], key: str, dim: int, what: str) -> torch.Tensor:
    if key not in stats:
        raise MinervaError(f"{what} stats have no {key!r} (pass {what}: {{'{key}': [...] }})")
    value = torch.as_tensor(np.asarray(stats[key], dtype=np.float32)).reshape(-1)
    if value.numel() != dim:
        raise MinervaError(f"{what} {key} has {value.numel()} values, expected {dim} (one per dimension)")
    if not bool(torch.isfinite(value).all()):
        raise MinervaError(
            f"{what} {key} has non-finite values {value.tolist()} (recompute the dataset stats)"
        )
    return value


def count_parameters(policy_or_config: MinervaPolicy | MinervaConfig) -> dict[str, int]:
    """Parameter counts: ``total`` (inference parameters), ``vision``, ``head``, ``conditioning``, and
    ``progress`` (training-only, not in ``total``). See the module docstring for the convention."""
    if isinstance(policy_or_config, MinervaConfig):
        with torch.device("meta"):
            policy = MinervaPolicy(policy_or_config)
    elif isinstance(policy_or_config, MinervaPolicy):
        policy = policy_or_config
    else:
        raise MinervaError(
            f"count_parameters takes a MinervaPolicy or MinervaConfig, got {type(policy_or_config).__name__}"
        )

    def n(module: nn.Module | None) -> int:
        return 0 if module is None else sum(p.numel() for p in module.parameters())

    counts = {
        "vision": n(policy.encoder),
        "head": n(policy.head),
        "conditioning": n(policy.state_mlp) + n(policy.task_embed),
        "progress": n(policy.progress),
    }
    counts["total"] = counts["vision"] + counts["head"] + counts["conditioning"]
    return {"total": counts["total"], **{k: v for k, v in counts.items() if k != "total"}}
