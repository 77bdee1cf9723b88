"""A simulated MINERVA family for tests and the efficiency benchmark: no training, binomial rollouts.

:class:`OracleBackend` maps knobs to a vision/head split, the split to effective parameters (the
allocation term), effective parameters to a success rate on the paper's scaling curve
(:data:`PAPER_CURVE`), and scales that by how far a training of ``steps`` got (the budget term);
a training-seed offset is added and each rollout succeeds with the result. It implements the same
:class:`~capfloor.search.backend.Backend` protocol as the real pipeline, so the planner and the
runner are tested and benchmarked on it.

Calibration (the constants are the defaults of :class:`OracleBackend`):

- **Allocation**, on the paper's vision-allocation ablation: at an equal ~1M total, moving vision from
  0.49M to 0.13M costs 1.41 points, and every split giving vision 50-80% lands in a flat 96.3-96.8
  band. Effective params are ``total * (w * v / v0 + (1 - w) * (1 - v) / (1 - v0))`` for the vision
  share ``v`` (``v0`` the uniform split's share, so the uniform family sits on the curve); ``w = 0.833``
  gives -1.41 points at 0.99M (0.13M vision) and 96.46-96.79% for shares 0.5-0.8.
- **Budget**, on the tabletop figures (task set version 1/2): at 1,500 steps the 0.09M scores 0% and
  the 0.54M 47-60%, at 12,000 steps 84% and 88-96%. A training first spends ``learn_delay * (0.54M /
  p) ** delay_exponent`` steps learning nothing, then closes the gap to its asymptote with time
  constant ``learn_steps``; the factor is normalised to 1 at ``full_steps``, where the curve holds.
  Fitted to the ratios success(1.5k) / success(12k): 0.54M 0.58, 0.24M 0.41, 0.09M 0 (delay 2.2k
  steps). The absolute levels stay the paper curve's (68.3% at 0.09M, not tabletop's 84%): the
  oracle is the paper's family trained at the paper's budget when ``steps == full_steps``.
- **Seeds**: a training seed moves the true success by ``N(0, sd)``, ``sd`` the between-seed SD the
  studies' training recipe (lr 2e-3) gave at the training's steps (``seed_sd_at`` on
  ``RECIPE_SEED_SD_POINTS``: 0.06 at the tabletop quick budget of 1,500 steps, where 4 seeds x 100
  rollouts of two sizes spread by a pooled 5.9 points; 0.01 at 12,000, where three 0.54M seeds agreed
  within 0.7 points and the paper's seeds within about a point); ``seed_sd`` overrides it. The lr-1e-3
  recipe spread twice as much (0.12, two seeds of one size 26-28 points apart on two CPUs): a study
  assumes that one by default (``capfloor.search.statistics.SEED_SD_POINTS``).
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

from capfloor.search.backend import Candidate, register_backend
from capfloor.search.statistics import RECIPE_SEED_SD_POINTS, Counts, seed_sd_at, stable_seed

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
    """A simulated family: success(vision params, head params, training steps), binomial rollouts.

    ``width`` scales both sides by ``width**2`` around ``base_params`` split ``vision_share`` /
    ``1 - vision_share``; ``keypoints`` multiplies the vision side, ``head_width`` the head's width (so
    its params by ``head_width**2``). A trained seed's true success is
    ``curve(effective params) * budget factor + N(0, sd)`` (``sd``: :meth:`seed_sd_at`; see the module
    docstring), each rollout succeeds with that probability. Everything is a deterministic function of
    ``(oracle_seed, knobs, steps, seed, init range)``, so a retried trial sees the same model. A trial at
    budget ``b`` trains ``round(b * steps)`` steps. ``train_seconds`` makes training take wall time, in
    resumable one-second steps recorded in ``trial_dir/oracle_train.json`` (for kill/resume tests).
    """

    curve: tuple[tuple[float, float], ...] = PAPER_CURVE
    base_params: float = 0.54e6
    seed_sd: float | None = None
    oracle_seed: int = 0
    suites: tuple[str, ...] = ("spatial", "object", "goal", "long")
    tasks_per_suite: int = 10
    n_init_states: int = 50
    train_seconds: float = 0.0
    vision_share: float = 0.6
    vision_weight: float = 0.833
    steps: int = 12000
    full_steps: int = 12000
    learn_delay: float = 340.0
    delay_exponent: float = 1.05
    learn_steps: float = 1340.0

    def seed_sd_at(self, steps: float) -> float:
        """The between-seed SD of a training of ``steps``: ``seed_sd``, else the measured one
        (:func:`capfloor.search.statistics.seed_sd_at` on ``RECIPE_SEED_SD_POINTS``)."""
        return float(self.seed_sd) if self.seed_sd is not None else seed_sd_at(steps, RECIPE_SEED_SD_POINTS)

    def true_success(self, params: float) -> float:
        """The curve at ``params`` (a uniform split trained ``full_steps``; mean over training seeds)."""
        xs = np.log10([p for p, _ in self.curve])
        ys = np.array([s for _, s in self.curve])
        return float(np.clip(np.interp(math.log10(params), xs, ys), 0.0, 1.0))

    def effective_params(self, vision: float, head: float) -> float:
        """The allocation term: the uniform-split size that scores like this split."""
        total = vision + head
        v, v0, w = vision / total, self.vision_share, self.vision_weight
        return total * (w * v / v0 + (1 - w) * (1 - v) / (1 - v0))

    def budget_factor(self, params: float, steps: float) -> float:
        """The budget term: the share of its asymptote a model of ``params`` reaches in ``steps``."""

        def reached(s: float) -> float:
            delay = self.learn_delay * (0.54e6 / params) ** self.delay_exponent
            return 1.0 - math.exp(-max(0.0, s - delay) / self.learn_steps)

        full = reached(self.full_steps)
        return min(1.0, reached(steps) / full) if full > 0 else 0.0

    def success(self, vision: float, head: float, steps: float | None = None) -> float:
        """Mean success over training seeds of this split trained ``steps`` (default ``self.steps``)."""
        p = self.effective_params(vision, head)
        steps = self.steps if steps is None else steps
        return self.true_success(p) * self.budget_factor(p, steps)

    def crossing(self, target: float) -> float:
        """Smallest params where the curve reaches ``target`` (the true floor at ``full_steps``)."""
        xs = np.log10([p for p, _ in self.curve])
        ys = np.array([s for _, s in self.curve])
        if ys[0] >= target:
            return float(10 ** xs[0])
        for i in range(1, len(xs)):
            if ys[i] >= target:
                t = (target - ys[i - 1]) / (ys[i] - ys[i - 1])
                return float(10 ** (xs[i - 1] + t * (xs[i] - xs[i - 1])))
        return math.inf

    def floor_at(self, target: float, steps: float) -> float:
        """Smallest uniform-split params reaching ``target`` after ``steps`` (the true floor there)."""
        lo, hi = math.log10(self.curve[0][0]) - 2, math.log10(self.curve[-1][0])
        share = self.vision_share
        if self.success(share * 10**hi, (1 - share) * 10**hi, steps) < target:
            return math.inf
        for _ in range(60):  # success is increasing in params along the uniform split
            mid = (lo + hi) / 2
            if self.success(share * 10**mid, (1 - share) * 10**mid, steps) >= target:
                hi = mid
            else:
                lo = mid
        return float(10**hi)

    def describe(self, knobs: dict[str, float], budget: float = 1.0) -> Candidate:
        width = float(knobs["width"])
        vision = self.vision_share * self.base_params * width**2 * float(knobs.get("keypoints", 1.0))
        head = (1 - self.vision_share) * self.base_params * (width * float(knobs.get("head_width", 1.0))) ** 2
        if "keypoints" not in knobs and "head_width" not in knobs:
            # The uniform split as before the split knobs existed (integer rounding of the old oracle).
            params = int(round(self.base_params * width**2))
            v_int = int(params * self.vision_share)
            return Candidate(
                dict(knobs), params, v_int, params - v_int, {"width": width}, self._steps(budget)
            )
        params = int(round(vision + head))
        return Candidate(
            dict(knobs), params, int(round(vision)), int(round(head)), {"width": width}, self._steps(budget)
        )

    def _steps(self, budget: float) -> int:
        return int(round(self.steps * budget))

    def train(self, candidate: Candidate, seed: int, trial_dir: Path) -> dict[str, Any]:
        trial_dir.mkdir(parents=True, exist_ok=True)
        state_path = trial_dir / "oracle_train.json"
        state = json.loads(state_path.read_text()) if state_path.exists() else {"seconds": 0, "starts": []}
        state["starts"].append(state["seconds"])  # > 0: this run resumed a checkpoint
        while state["seconds"] < self.train_seconds:
            time.sleep(min(1.0, self.train_seconds - state["seconds"]))
            state["seconds"] += 1
            state_path.write_text(json.dumps(state))
        steps = candidate.steps if candidate.steps is not None else self.steps
        # The old oracle's key for a width-only candidate at the default budget keeps its draws.
        key: tuple = (round(candidate.knobs["width"], 9), seed)
        extra = sorted((k, round(float(v), 9)) for k, v in candidate.knobs.items() if k != "width")
        if extra or steps != self.steps:
            key = (*key, *extra, steps)
        rng = np.random.default_rng(stable_seed(self.oracle_seed, *key))
        if len(key) == 2:  # the uniform split: on the curve at its exact params, as before the split
            p = float(candidate.params)
            mean = self.true_success(p) * self.budget_factor(p, steps)
            key = (candidate.knobs["width"], seed)
        else:
            mean = self.success(candidate.vision_params, candidate.head_params, steps)
        success = mean + rng.normal(0.0, self.seed_sd_at(steps))
        return {"success": float(np.clip(success, 0.0, 1.0)), "key": key}

    @contextlib.contextmanager
    def evaluator(self, model: dict[str, Any]) -> Iterator[Callable[..., Counts]]:
        def run(inits: range, on_rollout=None) -> Counts:  # drawn at once: no rollouts to count
            rng = np.random.default_rng(stable_seed(self.oracle_seed, model["key"], inits.start, inits.stop))
            n = self.tasks_per_suite * len(inits)
            return Counts({s: [int(rng.binomial(n, model["success"])), n] for s in self.suites})

        yield run


def _from_spec(cfg: Any, spec: dict[str, Any]) -> OracleBackend:
    kwargs = dict(spec)
    if "curve" in kwargs:
        kwargs["curve"] = tuple(tuple(p) for p in kwargs["curve"])
    if "suites" in kwargs:
        kwargs["suites"] = tuple(kwargs["suites"])
    return OracleBackend(**kwargs)


register_backend("oracle", _from_spec)
