"""Variants chosen by name: one small registry, behind the executors here and capfloor's task sets,
search backends and export formats (``capfloor.common.registry`` raises ``CapfloorError`` instead).

    EXECUTORS = Registry("executor")
    EXECUTORS.register("chunking", ChunkingExecutor)
    EXECUTORS.get("chunking")  # -> ChunkingExecutor; an unknown name: a one-line MinervaError

A registry holds what was registered under each name (a factory, a function), in registration order;
calling it is the caller's business, since each kind takes its own arguments.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from typing import Generic, TypeVar

from minerva_models.errors import MinervaError

__all__ = ["Registry"]

T = TypeVar("T")


class Registry(Generic[T]):
    """Entries of one kind by name.

    Args:
        kind: what the entries are, for the unknown-name error (``"task set"``).
        modules: modules that register the built-in entries when imported; they are imported on the
            first lookup, not here, because they import the module that holds this registry. A module
            that is itself not installed is skipped (a missing dependency of one still raises).
        hint: what else the user may pass, appended to the error's list of names
            (``"or module:factory for your own"``).

    Registering a name again replaces its entry (a user's own ``tabletop`` overrides the built-in).
    """

    error: type[Exception] = MinervaError
    """What an unknown name raises."""

    def __init__(self, kind: str, modules: tuple[str, ...] = (), hint: str = ""):
        self.kind = kind
        self._modules = modules
        self._hint = hint
        self._entries: dict[str, T] = {}

    def register(self, name: str, entry: T) -> None:
        """Make ``entry`` available as ``name``."""
        self._entries[name] = entry

    def _load_builtins(self) -> None:
        for module in self._modules:
            try:
                importlib.import_module(module)
            except ModuleNotFoundError as exc:
                if exc.name != module:
                    raise

    def names(self) -> list[str]:
        """The registered names, in registration order."""
        self._load_builtins()
        return list(self._entries)

    def get(self, name: str) -> T:
        """The entry registered as ``name``.

        Raises:
            error: ``unknown <kind> 'name' (valid: a, b[, hint])`` when there is none.
        """
        self._load_builtins()
        if name not in self._entries:
            valid = ", ".join(self._entries) or "none registered"
            hint = f", {self._hint}" if self._hint else ""
            raise self.error(f"unknown {self.kind} {name!r} (valid: {valid}{hint})")
        return self._entries[name]

    def __contains__(self, name: object) -> bool:
        self._load_builtins()
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.names())
