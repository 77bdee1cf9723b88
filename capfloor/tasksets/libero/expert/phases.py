"""The phase machine that the scripted LIBERO expert and each of its skills run.

A machine is in one phase at a time and steps it once per control step. Its phase table, ``PHASES``,
maps each phase's name to the method that steps it; that method returns the step's command, or None
once it has moved to another phase, which is then stepped in the same control step (a few phase
changes may happen within one). ``count`` is the steps spent in the phase (1 on its first), and
``history`` every phase entered, in order (what tests and failure messages read).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

__all__ = ["PhaseMachine", "SkillCommand"]

# A skill's step: the grip-site target, the approach axis (where the fingers point), the wanted closing
# axis (None: keep) and the gripper command (-1 open, +1 close).
SkillCommand = tuple[np.ndarray, np.ndarray, np.ndarray | None, float]


class PhaseMachine:
    """A phase table and its bookkeeping (see the module docstring); subclasses fill ``PHASES``."""

    PHASES: ClassVar[dict[str, Callable[..., Any]]] = {}
    phase: str
    count: int
    history: list[str]

    def _enter(self, phase: str) -> None:
        self.phase = phase
        self.count = 0
        self.history.append(phase)

    def _advance(self, changes: int, default: Any, *args: Any) -> Any:
        """Step the current phase with ``args``, and each phase it moves to, at most ``changes`` in all:
        the first command returned, or ``default`` if none came."""
        for _ in range(changes):
            self.count += 1
            step = self.PHASES.get(self.phase)
            if step is None:
                raise AssertionError(f"unknown phase {self.phase}")
            command = step(self, *args)
            if command is not None:
                return command
        return default
