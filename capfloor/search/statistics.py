"""The search's statistics: per-suite rollout counts and the sequential test.

:class:`SequentialTest` decides a candidate against the target from batches of rollouts. Its
interval is :func:`capfloor.common.stats.wilson_interval`, the one interval capfloor reports (evaluation,
search, sweep and report alike).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from capfloor.common.stats import wilson_interval
from capfloor.configs.study import StudyConfig

__all__ = ["Counts", "SequentialTest", "stable_seed"]


@dataclass
class Counts:
    """Rollout successes per suite: ``{suite: [successes, rollouts]}``."""

    per_suite: dict[str, list[int]] = field(default_factory=dict)

    def merge(self, other: Counts) -> Counts:
        out = {s: list(v) for s, v in self.per_suite.items()}
        for suite, (k, n) in other.per_suite.items():
            prev = out.setdefault(suite, [0, 0])
            prev[0] += int(k)
            prev[1] += int(n)
        return Counts(out)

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
        return self.target - min(self.indifference, self.target / 2)

    @property
    def p1(self) -> float:
        return self.target + min(self.indifference, (1 - self.target) / 2)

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


def stable_seed(*parts: Any) -> int:
    """A 64-bit seed that is a pure function of ``parts`` (the same on every machine and run)."""
    digest = hashlib.sha256(repr(parts).encode()).digest()
    return int.from_bytes(digest[:8], "little")
