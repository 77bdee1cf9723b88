"""The search's statistics: per-suite rollout counts, the rollout test and the seed-level test.

A capacity floor is a claim about a size: "a model this small, trained on these demos, meets the
target on average over training seeds". Two tests serve it:

- :class:`SequentialTest` (rollouts) watches one training seed's evaluation in batches of init states
  and stops it early once that seed's own rate is clearly above or below the target. It saves
  rollouts; it decides nothing about the size.
- :class:`SeedTest` (seeds) decides the size: a sequential probability ratio test over training
  seeds, each seed's rate ``x_i ~ N(mu, seed_sd**2 + p(1 - p) / n_i)`` (a random-effects model with
  the between-seed SD ``seed_sd`` taken as known, plus that seed's binomial rollout noise), of
  ``mu = target - indifference`` against ``mu = target + indifference``. Seeds are added until it
  decides or ``max_seeds`` is reached (then the likelihood ratio decides against the midpoint of its
  bounds). The SD it uses is the assumed one updated with the study's own seeds
  (:func:`updated_seed_sd`). At that ``seed_sd`` it passes a size whose seed mean is at most
  ``target - indifference`` with probability at most ``alpha`` and fails one at ``target +
  indifference`` or above with at most ``beta`` (Wald's bounds; the truncation adds a little);
  ``benchmarks/search_efficiency.py`` measures both.

:func:`seed_sd_at` is the between-seed SD measured at a training budget: of the noisiest recipe
measured, the default of ``decision.seed_sd``, or of the recipe the studies train, the oracle's.
Rollout intervals are :func:`capfloor.common.stats.wilson_interval`; a size's seed-aware interval
is :meth:`SeedTest.interval`.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from capfloor.common.stats import wilson_interval
from capfloor.configs.study import StudyConfig

__all__ = [
    "Counts",
    "RECIPE_SEED_SD_POINTS",
    "SeedRate",
    "SeedTest",
    "SequentialTest",
    "measured_seed_sd",
    "updated_seed_sd",
    "zone",
    "seed_sd_at",
    "stable_seed",
]


@dataclass
class Counts:
    """Rollout successes per suite, ``{suite: [successes, rollouts]}``, and per task where the
    backend knows its tasks (``{task name: [successes, rollouts]}``; empty for the oracle)."""

    per_suite: dict[str, list[int]] = field(default_factory=dict)
    per_task: dict[str, list[int]] = field(default_factory=dict)

    def merge(self, other: Counts) -> Counts:
        suites = _add_counts(self.per_suite, other.per_suite)
        return Counts(suites, _add_counts(self.per_task, other.per_task))

    @property
    def successes(self) -> int:
        return sum(k for k, _ in self.per_suite.values())

    @property
    def rollouts(self) -> int:
        return sum(n for _, n in self.per_suite.values())

    @property
    def overall(self) -> float:
        """Mean of the suite means (the paper's "average"); 0 without rollouts."""
        rates = [k / n for k, n in self.per_suite.values() if n]
        return float(np.mean(rates)) if rates else 0.0


def _add_counts(a: dict[str, list[int]], b: dict[str, list[int]]) -> dict[str, list[int]]:
    out = {key: list(v) for key, v in a.items()}
    for key, (k, n) in b.items():
        prev = out.setdefault(key, [0, 0])
        prev[0] += int(k)
        prev[1] += int(n)
    return out


def zone(target: float, indifference: float) -> tuple[float, float]:
    """The indifference zone ``(p0, p1)`` around ``target`` that both tests share: ``indifference``
    either side, but never more than half the distance to 0 or to 1 (see :class:`SequentialTest`)."""
    return target - min(indifference, target / 2), target + min(indifference, (1 - target) / 2)


@dataclass(frozen=True)
class SequentialTest:
    """SPRT of ``H0: p = p0`` against ``H1: p = p1`` over pooled rollouts, ``p0 < target < p1``.

    The zone is ``indifference`` either side of the target, but never more than half the distance
    to 0 or to 1: ``p1 = target + min(d, (1 - target) / 2)``. H1 must stay strictly below 1, since
    under ``p1 = 1`` a single failed rollout makes the likelihood ratio minus infinity and fails any
    candidate, however good (at target 0.95 and d = 0.1, a 39/40 candidate failed). A target of 1
    has no such zone and is refused: no finite number of rollouts shows ``p = 1``.

    ``check`` after each batch returns ``"pass"``, ``"fail"`` or None (keep sampling); ``final`` decides
    when the rollout budget is spent (pass when the likelihood ratio favours H1).
    """

    target: float
    indifference: float = 0.01
    alpha: float = 0.05
    beta: float = 0.05
    ucb_confidence: float = 0.99

    def __post_init__(self) -> None:
        if not 0 < self.target < 1:
            raise ValueError(f"SequentialTest.target={self.target!r} (must be in (0, 1))")
        if not self.indifference > 0:
            raise ValueError(f"SequentialTest.indifference={self.indifference!r} (must be > 0)")

    @property
    def p0(self) -> float:
        return zone(self.target, self.indifference)[0]

    @property
    def p1(self) -> float:
        return zone(self.target, self.indifference)[1]

    def llr(self, k: int, n: int) -> float:
        """Log-likelihood ratio of H1 over H0 after ``k`` successes in ``n`` rollouts."""
        p0, p1 = self.p0, self.p1
        return k * math.log(p1 / p0) + (n - k) * math.log((1 - p1) / (1 - p0))

    def hopeless(self, k: int, n: int) -> bool:
        """The Wilson upper bound is below the indifference zone: no more rollouts can save it."""
        return n > 0 and wilson_interval(k, n, 2 * self.ucb_confidence - 1)[1] < self.p0

    def check(self, k: int, n: int) -> tuple[str, str] | None:
        """``(verdict, rule)`` once the evidence is conclusive, else None."""
        if self.hopeless(k, n):
            return "fail", "ucb"
        llr = self.llr(k, n)
        if llr >= math.log((1 - self.beta) / self.alpha):
            return "pass", "sprt"
        if llr <= math.log(self.beta / (1 - self.alpha)):
            return "fail", "sprt"
        return None

    def final(self, k: int, n: int) -> tuple[str, str]:
        return ("pass" if self.llr(k, n) >= 0 else "fail"), "budget"

    @classmethod
    def from_study(cls, cfg: StudyConfig) -> SequentialTest:
        d = cfg.decision
        return cls(cfg.target, d.indifference, d.alpha, d.beta, d.ucb_confidence)


# Between-seed SD of closed-loop success against training steps, measured on tabletop (batch 32, 20
# demos per task), log-linear between two budgets and held constant outside them.
# SEED_SD_POINTS, what a study assumes unless it sets ``decision.seed_sd``: the noisiest recipe
# measured, lr 1e-3. At 1,500 steps 0.122M 10% vs 36%, 0.357M 29% vs 57% (AVX2) and 45% vs 61%
# (AVX-512); 4 seeds x 100 rollouts of 0.236M and 0.357M pooled SD 0.165: about 0.10-0.15. At 12,000
# steps three 0.54M seeds within 0.7 points, and the paper's own seeds about 0.01.
SEED_SD_POINTS: tuple[tuple[float, float], ...] = ((1500.0, 0.12), (12000.0, 0.01))
# RECIPE_SEED_SD_POINTS, the oracle's default: the recipe studies/tabletop.yaml trains (lr 2e-3). At
# 1,500 steps, 4 seeds x 100 rollouts of 0.236M (43/52/53/50%) and 0.357M (53/67/52/61%), pooled SD
# 0.059 with the rollouts' binomial noise in it, 0.036 without (benchmarks/seed_spread.py,
# docs/results.md); 0.06 taken. 12,000 steps not measured at lr 2e-3: the lr-1e-3 point kept.
RECIPE_SEED_SD_POINTS: tuple[tuple[float, float], ...] = ((1500.0, 0.06), (12000.0, 0.01))


def seed_sd_at(steps: float, points: tuple[tuple[float, float], ...] = SEED_SD_POINTS) -> float:
    """The between-seed SD of success expected after ``steps`` training steps (``points``: the
    assumed :data:`SEED_SD_POINTS`, or the adopted recipe's :data:`RECIPE_SEED_SD_POINTS`)."""
    (s0, v0), (s1, v1) = points
    t = (math.log(max(steps, 1.0)) - math.log(s0)) / (math.log(s1) - math.log(s0))
    t = min(1.0, max(0.0, t))
    return float(math.exp(math.log(v0) + t * (math.log(v1) - math.log(v0))))


@dataclass(frozen=True)
class SeedRate:
    """One training seed's evaluation: its success rate (mean of suite means) over ``n`` rollouts,
    ``k`` of them successes, and whether it ran the whole evaluation (``full``)."""

    seed: int
    rate: float
    k: int
    n: int
    full: bool = True


@dataclass(frozen=True)
class SeedTest:
    """The seed-level SPRT of a size's mean success over training seeds (see the module docstring).

    ``check`` returns ``"pass"``, ``"fail"`` or None (add a seed); ``final`` decides once
    ``max_seeds`` seeds are in (the likelihood ratio against the midpoint of its two bounds);
    ``interval`` is the seed mean's normal interval under the same random-effects model.
    """

    target: float
    indifference: float
    seed_sd: float
    alpha: float = 0.05
    beta: float = 0.05

    def __post_init__(self) -> None:
        if not 0 < self.target < 1:
            raise ValueError(f"SeedTest.target={self.target!r} (must be in (0, 1))")
        if not self.seed_sd >= 0:
            raise ValueError(f"SeedTest.seed_sd={self.seed_sd!r} (must be >= 0)")

    @property
    def p0(self) -> float:
        return zone(self.target, self.indifference)[0]

    @property
    def p1(self) -> float:
        return zone(self.target, self.indifference)[1]

    def variance(self, s: SeedRate) -> float:
        """The seed's rate's variance about the size's mean: between seeds plus its rollouts'."""
        p = (s.k + 0.5) / (s.n + 1.0)  # never 0: a 0/20 seed still carries rollout noise
        return self.seed_sd**2 + p * (1 - p) / max(s.n, 1)

    def llr(self, seeds: list[SeedRate]) -> float:
        """Log-likelihood ratio of ``mu = p1`` over ``mu = p0`` given the seeds' rates."""
        p0, p1 = self.p0, self.p1
        return float(sum(((s.rate - p0) ** 2 - (s.rate - p1) ** 2) / (2 * self.variance(s)) for s in seeds))

    def check(self, seeds: list[SeedRate]) -> str | None:
        if not seeds:
            return None
        llr = self.llr(seeds)
        if llr >= math.log((1 - self.beta) / self.alpha):
            return "pass"
        if llr <= math.log(self.beta / (1 - self.alpha)):
            return "fail"
        return None

    def final(self, seeds: list[SeedRate]) -> str:
        """The verdict at ``max_seeds``: the likelihood ratio against the midpoint of the two bounds
        (0 when ``alpha == beta``), so a truncated test keeps the asymmetry of its error rates."""
        upper = math.log((1 - self.beta) / self.alpha)
        lower = math.log(self.beta / (1 - self.alpha))
        return "pass" if self.llr(seeds) >= (upper + lower) / 2 else "fail"

    def standard_error(self, seeds: list[SeedRate]) -> float:
        """The seed mean's standard error: each seed weighs the same, its variance :meth:`variance`."""
        return math.sqrt(sum(self.variance(s) for s in seeds)) / len(seeds)

    def interval(self, seeds: list[SeedRate], confidence: float = 0.95) -> tuple[float, float, float]:
        """``(mean, low, high)`` of the seed mean: each seed weighs the same, its variance
        :meth:`variance` (so one seed's interval is as wide as the seeds are known to spread)."""
        from scipy.stats import norm

        if not seeds:
            return 0.0, 0.0, 1.0
        mean = float(np.mean([s.rate for s in seeds]))
        se = self.standard_error(seeds)
        z = float(norm.ppf(0.5 + confidence / 2))
        return mean, max(0.0, mean - z * se), min(1.0, mean + z * se)


# How many seeds' worth of spread the assumed between-seed SD counts for when it is updated with the
# study's own seeds (:func:`updated_seed_sd`): a scaled inverse-chi-squared prior with 4 degrees of freedom.
PRIOR_DF = 4.0


def updated_seed_sd(assumed: float, groups: list[list[SeedRate]]) -> float:
    """The assumed between-seed SD updated with the spread of the study's seeds: the conjugate
    (scaled inverse-chi-squared) update ``(PRIOR_DF * assumed**2 + sum df_i s_i**2) / (PRIOR_DF + sum
    df_i)`` over sizes with two or more fully evaluated seeds (``s_i``: their between-seed spread, see
    :func:`measured_seed_sd`). Seeds that agree as assumed leave it near ``assumed``; seeds far apart
    widen it, so the test does not trust seeds to agree more than they were seen to."""
    num, den = _spread(groups)
    return math.sqrt((PRIOR_DF * assumed**2 + num) / (PRIOR_DF + den))


def measured_seed_sd(groups: list[list[SeedRate]]) -> float | None:
    """The between-seed SD pooled over sizes with two or more fully evaluated seeds (method of
    moments: each size's sample variance of seed rates less its mean rollout variance), or None."""
    num, den = _spread(groups)
    return math.sqrt(num / den) if den else None


def _spread(groups: list[list[SeedRate]]) -> tuple[float, float]:
    """``(sum df_i s_i**2, sum df_i)`` over sizes with two or more fully evaluated seeds."""
    num = den = 0.0
    for seeds in groups:
        full = [s for s in seeds if s.full]
        if len(full) < 2:
            continue
        rates = np.array([s.rate for s in full])
        rollout = np.mean(
            [(s.k + 0.5) / (s.n + 1) * (1 - (s.k + 0.5) / (s.n + 1)) / max(s.n, 1) for s in full]
        )
        num += (len(full) - 1) * max(0.0, float(rates.var(ddof=1)) - float(rollout))
        den += len(full) - 1
    return num, den


def stable_seed(*parts: Any) -> int:
    """A 64-bit seed that is a pure function of ``parts`` (the same on every machine and run)."""
    digest = hashlib.sha256(repr(parts).encode()).digest()
    return int.from_bytes(digest[:8], "little")
