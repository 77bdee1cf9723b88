"""The statistics capfloor reports: binomial intervals, and paired comparisons of two evaluations.

Every success rate capfloor prints carries a Wilson score interval (:func:`wilson_interval`, scipy's
``binomtest(k, n).proportion_ci("wilson")``). Two policies evaluated on the same (task, init state)
rollouts are compared pairwise (:func:`paired_comparison`): the difference of their success rates with
a 95% interval, and McNemar's exact test on the discordant pairs (a rollout one policy solves and the
other does not), which is what a same-inits design buys over two independent binomials.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["wilson_interval", "PairedComparison", "paired_comparison", "mcnemar_p"]


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of ``k`` successes in ``n`` trials (Newcombe 1998, method 3).

    It stays inside [0, 1] and is sensible at ``k = 0`` and ``k = n``; ``n = 0`` gives ``(0, 1)``.
    """
    if n <= 0:
        return 0.0, 1.0
    if isinstance(k, bool) or not 0 <= k <= n:
        raise ValueError(f"wilson_interval needs 0 <= k <= n, got k={k}, n={n}")
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return max(0.0, float(ci.low)), min(1.0, float(ci.high))


def mcnemar_p(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value: under H0 each discordant pair favours either side with 1/2."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(only_a, n, 0.5).pvalue)


@dataclass(frozen=True)
class PairedComparison:
    """Policy A against policy B over the same rollouts.

    Attributes:
        n: paired rollouts.
        a_successes / b_successes: successes of each.
        only_a / only_b: discordant pairs (A succeeded and B failed / the reverse).
        diff: ``(a_successes - b_successes) / n``.
        ci95: 95% interval of ``diff`` (Wald on the paired differences with a continuity-free
            variance ``(b + c - (b - c)^2 / n) / n^2``; it is the interval McNemar's test inverts).
        p_value: exact McNemar p-value.
    """

    n: int
    a_successes: int
    b_successes: int
    only_a: int
    only_b: int
    diff: float
    ci95: tuple[float, float]
    p_value: float

    def to_json(self) -> dict:
        return {
            "n": self.n,
            "a_successes": self.a_successes,
            "b_successes": self.b_successes,
            "only_a": self.only_a,
            "only_b": self.only_b,
            "diff": self.diff,
            "ci95": list(self.ci95),
            "p_value": self.p_value,
        }


def paired_comparison(a: Sequence[bool], b: Sequence[bool], z: float = 1.96) -> PairedComparison:
    """Compare outcomes ``a[i]`` and ``b[i]`` of the same rollout ``i`` (equal lengths)."""
    if len(a) != len(b):
        raise ValueError(f"paired outcomes need equal lengths, got {len(a)} and {len(b)}")
    n = len(a)
    only_a = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    only_b = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    ka, kb = sum(bool(x) for x in a), sum(bool(y) for y in b)
    if n == 0:
        return PairedComparison(0, 0, 0, 0, 0, 0.0, (-1.0, 1.0), 1.0)
    diff = (only_a - only_b) / n
    var = max(only_a + only_b - (only_a - only_b) ** 2 / n, 0.0) / (n * n)
    half = z * math.sqrt(var)
    ci = (max(-1.0, diff - half), min(1.0, diff + half))
    return PairedComparison(n, ka, kb, only_a, only_b, diff, ci, mcnemar_p(only_a, only_b))
