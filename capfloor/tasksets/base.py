"""The task-set protocol every simulator-backed benchmark implements.

A task set is an ordered list of :class:`Task` (the order fixes the task ids the policy's embedding
table is indexed by), the views and state/action sizes its env produces, where its demos live,
``make_env(task)`` and optional capabilities (a scripted expert, a version, ...), whose defaults
:class:`TaskSetBase` holds. Observation keys follow lerobot's naming: ``observation.images.<view>``
holds a uint8 ``(H, W, 3)`` frame and ``observation.state`` a float32 ``(state_dim,)`` vector.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from capfloor.common.errors import CapfloorError

__all__ = [
    "OBS_IMAGES",
    "OBS_STATE",
    "ACTION",
    "Task",
    "Env",
    "TaskSet",
    "TaskSetBase",
    "REQUIRED_MEMBERS",
    "OPTIONAL_MEMBERS",
    "check_taskset",
    "image_key",
    "normalize_instruction",
    "task_list_change",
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


class TaskSet(Protocol):
    """What a benchmark provides to capfloor: every member a caller uses, required or optional.

    Required:
        name: registry name (``tabletop``, ``libero_object``, ...).
        tasks: ordered tasks; ``tasks[i].task_id == i`` unless tasks share an instruction (LIBERO-90).
        views: camera names; images are under ``observation.images.<view>``.
        state_dim / action_dim: sizes of ``observation.state`` and ``action``.
        resolution: camera resolution (square) the env renders and the demos are written at.
        fps: control frequency in Hz (the dataset's fps).
        n_init_states: number of fixed evaluation init states per task.
        dataset: default demo location (a local LeRobot dataset root or a hub repo id), or None.
        make_env(task, resolution=None): the task's :class:`Env`, rendering at ``resolution`` (default
            :attr:`resolution`).
        available(): whether the simulator can run here; the reason (or install hint) when it cannot.

    Optional, with the defaults of :class:`TaskSetBase`:
        version: raised when a task's scene or init states change under the same task names, so that
            demos and studies of the older version are not reused. Default 1.
        n_task_ids: rows of the policy's task embedding, the number of distinct task ids. Default
            computed from :attr:`tasks`.
        max_live_envs: how many envs one eval worker keeps alive, for heavy envs (ten LIBERO-Object
            camera envs held 9.4 GB in one worker). Default None: one per task, never closed.
        feature_names: per-dimension names written into recorded demos, ``{"observation.state":
            {"motors": [...]}, "action": {...}}``. Default None.
        make_expert(env, noise=0.0, seed=0): a scripted expert for ``env``, an object with ``reset()``
            and ``act(obs) -> action`` (and optionally ``label``, the noise-free action recorded for the
            last ``act``). Default None: no expert, so no ``capfloor demos`` and no ``expert`` rollouts.
        make_demo_source(task, resolution=None, noise=0.0, seed=0): the task's demo episodes, an object
            with ``episode(index) -> frames | None`` and ``close()``, recorded in per-task parts that a
            rerun resumes. Default None: demos are the expert's rollouts in ``make_env``'s env.

    A task set from ``--tasks module:factory`` that does not subclass :class:`TaskSetBase` must define
    all of them; :func:`check_taskset` names the missing ones in a one-line error.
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
    version: int
    n_task_ids: int
    max_live_envs: int | None
    feature_names: dict[str, dict[str, list[str]]] | None
    make_expert: Callable[..., Any] | None
    make_demo_source: Callable[..., Any] | None

    def make_env(self, task: Task, resolution: int | None = None) -> Env: ...

    def available(self) -> tuple[bool, str]: ...


REQUIRED_MEMBERS = (
    "name",
    "tasks",
    "views",
    "state_dim",
    "action_dim",
    "resolution",
    "fps",
    "n_init_states",
    "dataset",
    "make_env",
    "available",
)
OPTIONAL_MEMBERS = (
    "version",
    "n_task_ids",
    "max_live_envs",
    "feature_names",
    "make_expert",
    "make_demo_source",
)


class TaskSetBase:
    """The defaults of :class:`TaskSet`'s optional members; every task set subclasses it.

    A subclass sets the required members (class attributes, ``__init__`` or properties) and overrides
    the optional ones it has: a class attribute (``version = 2``, ``max_live_envs = 2``) or a method
    (``make_expert``). Callers read every member plainly; a capability that may be absent is None.
    """

    version: int = 1
    max_live_envs: int | None = None
    feature_names: dict[str, dict[str, list[str]]] | None = None
    make_expert: Callable[..., Any] | None = None
    make_demo_source: Callable[..., Any] | None = None

    @property
    def n_task_ids(self) -> int:
        """Distinct task ids: ``len(tasks)`` unless tasks share one (LIBERO-90: 74 for 90 tasks)."""
        return len({task.task_id for task in self.tasks})


def check_taskset(taskset: object, origin: str) -> TaskSet:
    """``taskset`` if it has every :class:`TaskSet` member, found without calling any (a property that
    needs the simulator is not run); ``origin`` names it in the error.

    Raises:
        CapfloorError: naming the missing members and how to supply them, on one line.
    """
    absent = object()
    missing = [
        m
        for m in (*REQUIRED_MEMBERS, *OPTIONAL_MEMBERS)
        if inspect.getattr_static(taskset, m, absent) is absent
    ]
    if not missing:
        return taskset  # type: ignore[return-value]
    required = [m for m in missing if m in REQUIRED_MEMBERS]
    if required:
        how = "define them; see capfloor.tasksets.TaskSet"
    else:
        how = "subclass capfloor.tasksets.TaskSetBase, which gives them defaults"
    raise CapfloorError(f"task set {origin!r} has no {', '.join(missing)} ({how})")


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
