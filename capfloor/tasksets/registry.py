"""Task sets by name: the embedded ``tabletop`` suites, LIBERO, and users' own (``module:factory``)."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from capfloor.common.errors import CapfloorError
from capfloor.tasksets.base import TaskSet

__all__ = ["get_taskset", "register_taskset", "taskset_names"]

_REGISTRY: dict[str, Callable[[], TaskSet]] = {}
_BUILTIN_MODULES = ("capfloor.tasksets.tabletop", "capfloor.tasksets.libero")


def register_taskset(name: str, factory: Callable[[], TaskSet]) -> None:
    """Make ``factory()`` available as ``--tasks name``."""
    _REGISTRY[name] = factory


def _load_builtins() -> None:
    for module in _BUILTIN_MODULES:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise


def taskset_names() -> list[str]:
    """Names of all registered task sets, in registration order."""
    _load_builtins()
    return list(_REGISTRY)


def get_taskset(name: str) -> TaskSet:
    """Resolve ``--tasks NAME``: a registered name or ``package.module:factory``."""
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            raise CapfloorError(
                f"cannot import task-set module {module_name!r} "
                "(check the spelling and that it is on PYTHONPATH)"
            ) from exc
        factory = getattr(module, attr, None)
        if not callable(factory):
            raise CapfloorError(f"{module_name!r} has no callable {attr!r} (pass --tasks module:factory)")
        return factory()
    _load_builtins()
    if name not in _REGISTRY:
        raise CapfloorError(
            f"unknown task set {name!r} (valid: {', '.join(_REGISTRY)}, or module:factory for your own)"
        )
    return _REGISTRY[name]()
