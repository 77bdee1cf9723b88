"""``MinervaPolicy`` for lerobot: a ``minerva_models.MinervaPolicy`` behind lerobot's policy interface.

The model, its losses and its execution strategies are ``minerva_models``'; this file only moves
lerobot's batch layout in and out::

    lerobot batch (after the preprocessor)             minerva_models batch
    "observation.images.<view>": float (B, T, 3, H, W)  "observation.images": (B, T, V, 3, H, W) in [0, 255]
        in [0, 1]; (B, 3, H, W) at inference
    "observation.state": (B, T, sd) normalised          "observation.state": the same numbers
    "action": (B, H, A) normalised, "action_is_pad"     the same
    "task_index": (B,) or "task": list[str]             "task_index": (B,)

The inner model keeps identity normalisation statistics: lerobot's processors normalise.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE
from torch import Tensor

import minerva_models as mm
from lerobot_policy_minerva.configuration_minerva import MinervaConfig

__all__ = ["MinervaPolicy", "normalize_instruction", "dataset_task_instructions"]


def normalize_instruction(text: str) -> str:
    """Task strings match when they differ only in case, whitespace and trailing full stops (as capfloor)."""
    return " ".join(str(text).split()).rstrip(".").lower()


def dataset_task_instructions(dataset_meta: Any) -> list[str]:
    """The dataset's tasks in ``task_index`` order (``LeRobotDatasetMetadata.tasks``: task -> index)."""
    tasks = dataset_meta.tasks
    order = sorted((int(row), str(task)) for task, row in zip(tasks.index, tasks["task_index"], strict=True))
    if [i for i, _ in order] != list(range(len(order))):
        raise ValueError(
            f"dataset task indices {[i for i, _ in order]} are not 0..{len(order) - 1} (re-index the dataset)"
        )
    return [task for _, task in order]


class MinervaPolicy(PreTrainedPolicy):
    """MINERVA (``minerva_models``) for ``lerobot-train`` / ``lerobot-eval`` / ``make_policy``.

    Args:
        config: the policy config; its ``task_instructions`` are filled from ``dataset_meta`` when empty.
        dataset_meta: the training dataset's ``LeRobotDatasetMetadata`` (``make_policy`` passes it).
    """

    config_class = MinervaConfig
    name = "minerva"

    def __init__(self, config: MinervaConfig, dataset_meta: Any = None, **kwargs: Any):
        super().__init__(config)
        if not config.task_instructions and dataset_meta is not None:
            config.task_instructions = dataset_task_instructions(dataset_meta)
        self.model = mm.MinervaPolicy(config.model_config())
        self.model.history_grad = config.history_grad
        self._task_ids = {normalize_instruction(t): i for i, t in enumerate(config.task_instructions)}
        kwargs = (
            {"coeff": config.temporal_ensemble_coeff}
            if config.execution == "temporal_ensembling"
            else {"horizon": config.n_action_steps}
        )
        self._executor = mm.make_executor(config.execution, self.model, **kwargs)
        self._started = False

    def get_optim_params(self) -> list[Tensor]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        """Start new episodes: the next ``select_action`` restarts the observation history."""
        self._started = False

    def forward(self, batch: dict[str, Any]) -> tuple[Tensor, dict[str, float]]:
        """Training loss of one lerobot batch (its observations carry ``n_obs_steps`` steps)."""
        images = self._frames(batch)
        state = batch[OBS_STATE]
        if state.ndim == 2:
            state = state[:, None]
        out = self.model.compute_loss(
            {
                "observation.images": images,
                OBS_STATE: state,
                ACTION: batch[ACTION],
                "action_is_pad": batch.get("action_is_pad"),
                "task_index": self._task_index(batch, images.shape[0]),
            }
        )
        return out["loss"], {"action_loss": out["action_loss"], "progress_loss": out["progress_loss"]}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        """Normalised chunk ``(B, chunk_size, A)`` from the observation steps in ``batch``.

        A batch with one step (``(B, 3, H, W)`` images) stands for a history of that step repeated,
        as at an episode's start; ``select_action`` keeps the real history.
        """
        images = self._frames(batch)
        state = batch[OBS_STATE]
        if state.ndim == 2:
            state = state[:, None]
        n = self.config.n_obs_steps
        if images.shape[1] == 1 and n > 1:
            images = images.expand(-1, n, -1, -1, -1, -1)
            state = state.expand(-1, n, -1)
        return self.model.predict_chunk(images, state, self._task_index(batch, images.shape[0]))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> Tensor:
        """One normalised action ``(B, A)`` for the newest observation ``(B, 3, H, W)`` images.

        The ``config.execution`` strategy of ``minerva_models`` runs it: the newest frame alone is
        encoded, the previous frames' features are reused, and with temporal ensembling every step
        replans and averages the chunks that predicted this step.
        """
        state = batch[OBS_STATE]
        if not self._started:
            self._executor.reset(self._task_index(batch, state.shape[0]).cpu())
            self._started = True
        # The executors read numpy-convertible observations, as an env gives them: uint8-range frames.
        obs = {
            f"{OBS_IMAGES}.{v}": (batch[f"{OBS_IMAGES}.{v}"] * 255.0).cpu() for v in self.config.view_names
        }
        obs[OBS_STATE] = state.cpu()
        action = self._executor.act(obs)  # (B, A) numpy
        return torch.as_tensor(action, device=state.device).reshape(state.shape[0], -1)

    def _frames(self, batch: dict[str, Any]) -> Tensor:
        """The cameras of ``batch`` as ``(B, T, V, 3, H, W)`` in [0, 255] (lerobot's are [0, 1])."""
        views = []
        for view in self.config.view_names:
            key = f"{OBS_IMAGES}.{view}"
            if key not in batch:
                raise ValueError(f"batch has no {key!r} (keys: {sorted(batch)})")
            img = batch[key]
            views.append(img[:, None] if img.ndim == 4 else img)  # (B, T, 3, H, W)
        return torch.stack(views, dim=2) * 255.0

    def _task_index(self, batch: dict[str, Any], b: int) -> Tensor:
        """Task ids ``(B,)``: the batch's ``task_index``, else its ``task`` strings looked up by name."""
        if batch.get("task_index") is not None:
            return torch.as_tensor(batch["task_index"]).reshape(-1).long()
        if batch.get("task") is not None:
            tasks = [batch["task"]] if isinstance(batch["task"], str) else list(batch["task"])
            unknown = [t for t in tasks if normalize_instruction(t) not in self._task_ids]
            if unknown:
                raise ValueError(
                    f"task {unknown[0]!r} is not one this policy was trained on (its tasks: "
                    f"{self.config.task_instructions})"
                )
            ids = [self._task_ids[normalize_instruction(t)] for t in tasks]
            return torch.tensor(ids * b if len(ids) == 1 else ids, dtype=torch.long)
        if len(self._task_ids) == 1:
            return torch.zeros(b, dtype=torch.long)
        raise ValueError("batch has neither 'task_index' nor 'task' (MINERVA is conditioned on the task)")
