"""The typed configs a study loads into: the study (search space, budget, decision), a training and
an evaluation."""

from capfloor.configs.eval import PERMUTATIONS, RUNTIMES, EvalOptions, permute_task_ids, policy_task_ids
from capfloor.configs.study import (
    STUDIES_DIR,
    DecisionConfig,
    EvalBudget,
    SpaceConfig,
    StudyConfig,
    apply_overrides,
    assign_fields,
    check_target,
    indifference_for_target,
    load_study,
    resolve_study,
    study_from_dict,
)
from capfloor.configs.train import (
    LONG_SUITE_WEIGHT,
    TrainConfig,
    build_model_config,
    check_model_matches,
    default_image_sizes,
    default_suite_weights,
    is_long_horizon_suite,
    model_config_for,
    task_id_count,
)

__all__ = [
    "LONG_SUITE_WEIGHT",
    "PERMUTATIONS",
    "RUNTIMES",
    "STUDIES_DIR",
    "DecisionConfig",
    "EvalBudget",
    "EvalOptions",
    "SpaceConfig",
    "StudyConfig",
    "TrainConfig",
    "apply_overrides",
    "assign_fields",
    "build_model_config",
    "check_model_matches",
    "check_target",
    "default_image_sizes",
    "default_suite_weights",
    "indifference_for_target",
    "is_long_horizon_suite",
    "load_study",
    "model_config_for",
    "permute_task_ids",
    "policy_task_ids",
    "resolve_study",
    "study_from_dict",
    "task_id_count",
]
