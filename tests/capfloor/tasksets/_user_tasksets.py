"""Task sets a user might pass as ``--tasks _user_tasksets:NAME``: one built on
:class:`~capfloor.tasksets.base.TaskSetBase` with none of the optional members, and duck-typed ones."""

from __future__ import annotations

from capfloor.tasksets.base import Task, TaskSetBase

TASKS = [
    Task(0, "push", "push_left", "push the block left", 30),
    Task(1, "push", "push_right", "push the block right", 30),
    Task(0, "push", "shove_left", "push the block left", 30),  # shares id 0, as LIBERO-90's repeats do
]


class MinimalTaskSet(TaskSetBase):
    """Only the required members; the optional ones come from the base class."""

    name = "minimal"
    views = ("image",)
    state_dim = 3
    action_dim = 2
    resolution = 16
    fps = 10
    n_init_states = 5

    def __init__(self, dataset: str | None = None):
        self.tasks = list(TASKS)
        self.dataset = dataset

    def make_env(self, task, resolution=None):
        raise NotImplementedError("no simulator in this test task set")

    def available(self):
        return True, "a test task set"


class DuckTaskSet:
    """The required members without the base class (an older plugin)."""

    name = "duck"
    views = ("image",)
    state_dim = 3
    action_dim = 2
    resolution = 16
    fps = 10
    n_init_states = 5
    dataset = None

    def __init__(self):
        self.tasks = list(TASKS[:2])

    def make_env(self, task, resolution=None):
        raise NotImplementedError

    def available(self):
        return True, "a test task set"


class CompleteDuckTaskSet(DuckTaskSet):
    """Every member, optional ones included, without the base class."""

    version = 3
    n_task_ids = 2
    max_live_envs = None
    feature_names = None
    make_expert = None
    make_demo_source = None


class NoEnvTaskSet(TaskSetBase):
    """The base class but no ``make_env`` nor ``fps``."""

    name = "no_env"
    tasks = list(TASKS[:1])
    views = ("image",)
    state_dim = 3
    action_dim = 2
    resolution = 16
    n_init_states = 5
    dataset = None

    def available(self):
        return True, ""


def minimal() -> MinimalTaskSet:
    return MinimalTaskSet()


def minimal_with_demos() -> MinimalTaskSet:
    return MinimalTaskSet(dataset="data/minimal")


def duck() -> DuckTaskSet:
    return DuckTaskSet()


def complete_duck() -> CompleteDuckTaskSet:
    return CompleteDuckTaskSet()


def no_env() -> NoEnvTaskSet:
    return NoEnvTaskSet()
