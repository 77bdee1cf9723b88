"""Task sets by name: the embedded ``tabletop`` suites, LIBERO, and users' own (``module:factory``)."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from capfloor.common.errors import CapfloorError
from capfloor.common.registry import Registry
from capfloor.tasksets.base import TaskSet, check_taskset

__all__ = ["TASKSETS", "get_taskset", "register_taskset", "taskset_names"]

# The built-in task sets register themselves when their modules are imported.
TASKSETS: Registry[Callable[[], TaskSet]] = Registry(
    "task set",
    modules=("capfloor.tasksets.tabletop", "capfloor.tasksets.libero"),
    hint="or module:factory for your own",
)


def register_taskset(name: str, factory: Callable[[], TaskSet]) -> None:
    """Make ``factory()`` available as ``--tasks name``."""
    TASKSETS.register(name, factory)


def taskset_names() -> list[str]:
    """Names of all registered task sets, in registration order."""
    return TASKSETS.names()


def _import_factory(spec: str) -> Callable[[], object]:
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise CapfloorError(
            f"cannot import task-set module {module_name!r} (check the spelling and that it is on PYTHONPATH)"
        ) from exc
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise CapfloorError(f"{module_name!r} has no callable {attr!r} (pass --tasks module:factory)")
    return factory


def get_taskset(name: str) -> TaskSet:
    """Resolve ``--tasks NAME``: a registered name or ``package.module:factory``.

    The task set must have every :class:`~capfloor.tasksets.base.TaskSet` member; one that does not
    subclass :class:`~capfloor.tasksets.base.TaskSetBase` and lacks some fails here, in one line.
    """
    factory = _import_factory(name) if ":" in name else TASKSETS.get(name)
    return check_taskset(factory(), name)
