"""The scripted LIBERO expert: a planner over the scene's goals, one module per skill."""

from capfloor.tasksets.libero.expert.expert import LiberoExpert
from capfloor.tasksets.libero.expert.planner import SUPPORTED_GOALS

__all__ = [
    "LiberoExpert",
    "SUPPORTED_GOALS",
]
