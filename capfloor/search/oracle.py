"""A simulated MINERVA family for tests and the efficiency benchmark: no training, binomial rollouts.

:class:`OracleBackend` maps a width to parameters and parameters to a true success rate on the
paper's scaling curve (:data:`PAPER_CURVE`), with a training-seed offset; each rollout succeeds with
that rate. It implements the same :class:`~capfloor.search.backends.Backend` protocol as the real
pipeline, so the planner and the runner are tested and benchmarked on it.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from capfloor.search.backends import Candidate
from capfloor.search.statistics import Counts, stable_seed

__all__ = ["OracleBackend", "PAPER_CURVE"]

# The paper's scaling figure: (total parameters, average success over 2,000 rollouts).
PAPER_CURVE: tuple[tuple[float, float], ...] = (
    (0.09e6, 0.683),
    (0.24e6, 0.886),
    (0.54e6, 0.9505),
    (0.99e6, 0.9675),
    (4.89e6, 0.9715),
    (9.66e6, 0.9745),
)


@dataclass
class OracleBackend:
    """A simulated family: params from the width, success from a scaling curve, binomial rollouts.

    ``params = base_params * width**2``; a trained seed's true success is the curve (piecewise linear
    in log10 params) plus a training-seed offset ``N(0, seed_sd)``; each rollout succeeds with that
    probability. Everything is a deterministic function of ``(oracle_seed, width, seed, init range)``,
    so a retried trial sees the same model. ``train_seconds`` makes training take wall time, in
    resumable one-second steps recorded in ``trial_dir/oracle_train.json`` (for kill/resume tests).
    """

    curve: tuple[tuple[float, float], ...] = PAPER_CURVE
    base_params: float = 0.54e6
    seed_sd: float = 0.005
    oracle_seed: int = 0
    suites: tuple[str, ...] = ("spatial", "object", "goal", "long")
    tasks_per_suite: int = 10
    n_init_states: int = 50
    train_seconds: float = 0.0

    def true_success(self, params: float) -> float:
        """The curve at ``params`` (mean over training seeds)."""
        xs = np.log10([p for p, _ in self.curve])
        ys = np.array([s for _, s in self.curve])
        return float(np.clip(np.interp(math.log10(params), xs, ys), 0.0, 1.0))

    def crossing(self, target: float) -> float:
        """Smallest params where the curve reaches ``target`` (the true floor)."""
        xs = np.log10([p for p, _ in self.curve])
        ys = np.array([s for _, s in self.curve])
        if ys[0] >= target:
            return float(10 ** xs[0])
        for i in range(1, len(xs)):
            if ys[i] >= target:
                t = (target - ys[i - 1]) / (ys[i] - ys[i - 1])
                return float(10 ** (xs[i - 1] + t * (xs[i] - xs[i - 1])))
        return math.inf

    def describe(self, knobs: dict[str, float]) -> Candidate:
        width = float(knobs["width"])
        params = int(round(self.base_params * width**2))
        return Candidate(dict(knobs), params, int(params * 0.6), params - int(params * 0.6), {"width": width})

    def train(self, candidate: Candidate, seed: int, trial_dir: Path) -> dict[str, Any]:
        trial_dir.mkdir(parents=True, exist_ok=True)
        state_path = trial_dir / "oracle_train.json"
        state = json.loads(state_path.read_text()) if state_path.exists() else {"seconds": 0, "starts": []}
        state["starts"].append(state["seconds"])  # > 0: this run resumed a checkpoint
        while state["seconds"] < self.train_seconds:
            time.sleep(min(1.0, self.train_seconds - state["seconds"]))
            state["seconds"] += 1
            state_path.write_text(json.dumps(state))
        rng = np.random.default_rng(stable_seed(self.oracle_seed, round(candidate.knobs["width"], 9), seed))
        success = self.true_success(candidate.params) + rng.normal(0.0, self.seed_sd)
        return {"success": float(np.clip(success, 0.0, 1.0)), "key": (candidate.knobs["width"], seed)}

    @contextlib.contextmanager
    def evaluator(self, model: dict[str, Any]) -> Iterator[Callable[[range], Counts]]:
        def run(inits: range) -> Counts:
            rng = np.random.default_rng(stable_seed(self.oracle_seed, model["key"], inits.start, inits.stop))
            n = self.tasks_per_suite * len(inits)
            return Counts({s: [int(rng.binomial(n, model["success"])), n] for s in self.suites})

        yield run
