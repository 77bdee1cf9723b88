"""Backends run a trial's two expensive parts: training one seed of a candidate, and its rollouts.

Here: the :class:`Backend` protocol, the :class:`Candidate` it describes and the backends by kind.
:class:`~capfloor.search.train_eval.TrainEvalBackend` is the real pipeline (``capfloor.train`` then
``capfloor.evaluate``); :class:`~capfloor.search.oracle.OracleBackend` simulates it. :func:`make_backend`
builds one from the spec a study stores, so ``capfloor worker`` can rebuild the backend from the
storage alone.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from capfloor.common.registry import Registry
from capfloor.configs.study import StudyConfig
from capfloor.search.statistics import Counts

__all__ = ["BACKENDS", "Backend", "Candidate", "backend_kinds", "make_backend", "register_backend"]


@dataclass
class Candidate:
    """One resolved point of the search space, at one training budget (``steps``; None: the study's)."""

    knobs: dict[str, float]
    params: int
    vision_params: int | None = None
    head_params: int | None = None
    config: dict[str, Any] = field(default_factory=dict)
    steps: int | None = None


class Backend(Protocol):
    """What a trial needs: resolve knobs, train one seed, evaluate batches of init states.

    ``describe`` resolves knobs at a training budget (a multiple of the study's steps; the candidate
    carries the steps it trains). ``train`` must resume from whatever it left in ``trial_dir`` (a
    retried trial calls it again with the same directory); ``evaluator`` yields a callable mapping a
    range of init indices to the per-suite counts over all tasks on those init states, calling its
    ``on_rollout(done, total, successes)`` keyword, where given, as rollouts finish.
    """

    n_init_states: int

    def describe(self, knobs: dict[str, float], budget: float = 1.0) -> Candidate: ...

    def train(self, candidate: Candidate, seed: int, trial_dir: Path) -> Any: ...

    def evaluator(self, model: Any) -> contextlib.AbstractContextManager[Callable[..., Counts]]: ...


BackendFactory = Callable[[StudyConfig, dict[str, Any]], Backend]
# Each built-in registers itself on import; loaded on first use, as they import this module.
BACKENDS: Registry[BackendFactory] = Registry(
    "backend", modules=("capfloor.search.train_eval", "capfloor.search.oracle")
)


def register_backend(name: str, factory: BackendFactory) -> None:
    """Make ``factory(cfg, spec)`` the backend of kind ``name`` (``spec``: the stored spec less ``kind``)."""
    BACKENDS.register(name, factory)


def backend_kinds() -> list[str]:
    """The registered backend kinds, in registration order."""
    return BACKENDS.names()


def make_backend(cfg: StudyConfig, spec: dict[str, Any]) -> Backend:
    """``{"kind": "train_eval"}`` or ``{"kind": "oracle", ...OracleBackend fields}``, or a registered kind."""
    factory = BACKENDS.get(spec.get("kind", "train_eval"))
    return factory(cfg, {k: v for k, v in spec.items() if k != "kind"})
