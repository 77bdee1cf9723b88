"""Task sets: the protocol and its defaults (:mod:`~capfloor.tasksets.base`), the registry by name
(:mod:`~capfloor.tasksets.registry`), the embedded ``tabletop`` suites and LIBERO."""

from capfloor.tasksets.base import ACTION, OBS_IMAGES, OBS_STATE, Env, Task, TaskSet, TaskSetBase, image_key
from capfloor.tasksets.registry import get_taskset, register_taskset, taskset_names

__all__ = [
    "ACTION",
    "OBS_IMAGES",
    "OBS_STATE",
    "Env",
    "Task",
    "TaskSet",
    "TaskSetBase",
    "image_key",
    "get_taskset",
    "register_taskset",
    "taskset_names",
]
