"""MINERVA's lerobot processors: what happens to a batch before and after the policy.

Before: rename observations (``lerobot-eval --rename_map`` overrides this step), add a batch axis,
move to the policy's device, normalise state (mean/std) and action (min/max to [-1, 1]). After:
unnormalise the action, move it to the CPU. The steps are lerobot's own, so ``lerobot-eval`` and
``lerobot-train --policy.path`` find the ``device_processor`` and ``rename_observations_processor``
they override.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.utils.constants import (
    OBS_STATE,
    POLICY_POSTPROCESSOR_DEFAULT_NAME,
    POLICY_PREPROCESSOR_DEFAULT_NAME,
)

from lerobot_policy_minerva.configuration_minerva import MinervaConfig

__all__ = ["make_minerva_pre_post_processors", "floor_state_std"]


def floor_state_std(
    stats: dict[str, dict[str, Any]] | None, floor: float
) -> dict[str, dict[str, Any]] | None:
    """``stats`` with the state std raised to ``floor`` (``minerva_models``' ``state_std_floor``).

    A state dimension that never moves in the demos has std 0; divided by lerobot's 1e-8 epsilon, the
    smallest drift at deployment would become a huge input. ``minerva_models`` clamps the std instead.
    """
    if not stats or OBS_STATE not in stats or "std" not in stats[OBS_STATE]:
        return stats
    state = dict(stats[OBS_STATE])
    state["std"] = torch.as_tensor(state["std"], dtype=torch.float32).clamp_min(floor)
    return {**stats, OBS_STATE: state}


def make_minerva_pre_post_processors(
    config: MinervaConfig,
    dataset_stats: dict[str, dict[str, Any]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """The (preprocessor, postprocessor) pair of a MINERVA policy; ``dataset_stats`` as lerobot's."""
    stats = floor_state_std(dataset_stats, config.state_std_floor)
    input_steps = [
        RenameObservationsProcessorStep(rename_map={}),
        AddBatchDimensionProcessorStep(),
        DeviceProcessorStep(device=config.device),
        NormalizerProcessorStep(
            features={**config.input_features, **config.output_features},
            norm_map=config.normalization_mapping,
            stats=stats,
            device=config.device,
        ),
    ]
    output_steps = [
        UnnormalizerProcessorStep(
            features=config.output_features, norm_map=config.normalization_mapping, stats=stats
        ),
        DeviceProcessorStep(device="cpu"),
    ]
    return (
        PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](
            steps=input_steps, name=POLICY_PREPROCESSOR_DEFAULT_NAME
        ),
        PolicyProcessorPipeline[PolicyAction, PolicyAction](
            steps=output_steps,
            name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
            to_transition=policy_action_to_transition,
            to_output=transition_to_policy_action,
        ),
    )
