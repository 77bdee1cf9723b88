"""Closed-loop evaluation: rollouts of a checkpoint (or the scripted expert) in worker processes."""

from capfloor.common.stats import wilson_interval
from capfloor.configs.eval import PERMUTATIONS, EvalOptions, permute_task_ids, policy_task_ids
from capfloor.evaluate.evaluator import DEFAULT_EPISODES, Evaluator, evaluate
from capfloor.evaluate.result import Episode, EvalResult
from capfloor.evaluate.worker import EXPERT

__all__ = [
    "DEFAULT_EPISODES",
    "EXPERT",
    "PERMUTATIONS",
    "Episode",
    "EvalOptions",
    "EvalResult",
    "Evaluator",
    "evaluate",
    "permute_task_ids",
    "policy_task_ids",
    "wilson_interval",
]
