"""The task-set protocol every simulator-backed benchmark implements.

A task set is an ordered list of :class:`Task` (the order fixes the task ids the policy's embedding
table is indexed by), the views and state/action sizes its env produces, where its demos live, and
``make_env(task)``. Observation keys follow lerobot's naming: ``observation.images.<view>`` holds a
uint8 ``(H, W, 3)`` frame and ``observation.state`` a float32 ``(state_dim,)`` vector.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = [
    "OBS_IMAGES",
    "OBS_STATE",
    "ACTION",
    "Task",
    "Env",
    "TaskSet",
    "image_key",
    "normalize_instruction",
    "task_list_change",
    "taskset_version",
]

OBS_IMAGES = "observation.images"
OBS_STATE = "observation.state"
ACTION = "action"


def image_key(view: str) -> str:
    """``"wrist"`` -> ``"observation.images.wrist"``."""
    return f"{OBS_IMAGES}.{view}"


def normalize_instruction(text: str) -> str:
    """Task strings compare case- and whitespace-insensitively (trailing full stops ignored)."""
    return " ".join(text.split()).rstrip(".").lower()


@dataclass(frozen=True)
class Task:
    """One task of a task set.

    Attributes:
        task_id: global index of the task in its task set; the policy's task embedding row.
        suite: suite the task belongs to (per-suite success is reported over these).
        name: short unique name, usable on the command line.
        instruction: the natural-language instruction, as stored in the dataset's task strings.
        max_steps: episode step limit used at evaluation.
    """

    task_id: int
    suite: str
    name: str
    instruction: str
    max_steps: int


@runtime_checkable
class Env(Protocol):
    """A closed-loop simulator for one task."""

    def reset(self, init_index: int) -> dict[str, np.ndarray]:
        """Reset to the task's evaluation init state ``init_index`` (0..49) and return the observation."""
        ...

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], bool, bool]:
        """Apply one action ``(action_dim,)`` in [-1, 1]; return ``(obs, success, done)``."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class TaskSet(Protocol):
    """What a benchmark provides to capfloor.

    Attributes:
        name: registry name (``tabletop``, ``libero_object``, ...).
        tasks: ordered tasks; ``tasks[i].task_id == i``.
        views: camera names; images are under ``observation.images.<view>``.
        state_dim / action_dim: sizes of ``observation.state`` and ``action``.
        resolution: camera resolution (square) the env renders and the demos are written at.
        fps: control frequency in Hz (the dataset's fps).
        n_init_states: number of fixed evaluation init states per task.
        dataset: default demo location (a local LeRobot dataset root or a hub repo id), or None.

    Optional: ``version`` (int, 1 when absent), raised when a task's scene or init states change
    under the same task names, so that demos and studies of the older version are not reused.
    """

    name: str
    tasks: list[Task]
    views: tuple[str, ...]
    state_dim: int
    action_dim: int
    resolution: int
    fps: int
    n_init_states: int
    dataset: str | None

    def make_env(self, task: Task, resolution: int | None = None) -> Env: ...

    def available(self) -> tuple[bool, str]:
        """Whether the simulator can run here; the reason (or install hint) when it cannot."""
        ...


def taskset_version(taskset: TaskSet) -> int:
    """The task set's ``version``: 1 unless it says otherwise (see :class:`TaskSet`)."""
    return int(getattr(taskset, "version", 1))


def task_list_change(old: list[str], new: list[str], old_version: int = 1, new_version: int = 1) -> str:
    """How task list ``old`` (of task-set version ``old_version``) differs from ``new``, for a one-line
    message; empty when they are the same."""
    gone = [n for n in old if n not in new]
    if gone:
        return f"{', '.join(gone[:3])} no longer in it"
    if old != new:
        return "its tasks or their order differ"
    if old_version != new_version:
        return f"version {old_version} of its scenes, now {new_version}"
    return ""
