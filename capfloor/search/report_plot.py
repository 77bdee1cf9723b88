"""The report's scaling figure: the logistic fitted to the seed means, and ``scaling.png``.

The curve is a three-parameter logistic in ``x = log10(params)``,
``success(x) = top * sigmoid(slope * (x - mid))`` with a free ``top`` in (0, 1], fitted by least
squares to each size's seed mean (mean success over its training seeds), each size weighted by its
number of seeds. A floor is a claim about the seed mean, so the curve is drawn through the same
numbers the decision uses. Fitted to pooled rollouts instead, the sizes evaluated in full on several
seeds outweighed a largest size stopped early on one seed, and the curve levelled off below it (40%
on the quick demo, whose 0.54M scored 60%). Its target crossing ``x*`` solves ``success(x*) = target``.

The figure (success vs log-params, like the paper's): each training seed as a small marker (hollow:
stopped early), each size's seed mean with its seed-aware 95% interval, one line per training budget,
per-suite seed means at the floor's budget, the fit, the target, the floor and its bracket.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["CurveFit", "fit_curve", "fmt_params", "plot_scaling", "suite_columns"]


@dataclass
class CurveFit:
    """``success(x) = top * sigmoid(slope * (x - mid))`` with ``x = log10(params)``."""

    top: float
    slope: float
    mid: float
    crossing_params: float | None

    def __call__(self, params: np.ndarray | float) -> np.ndarray:
        x = np.log10(params)
        return self.top / (1 + np.exp(-self.slope * (x - self.mid)))


# Bounds of the fit: a slope past 60 per decade is a step (the crossing is then the step's position).
_SLOPE = (0.05, 60.0)


def fit_curve(points: list[tuple[float, float, float]], target: float) -> CurveFit | None:
    """Fit the logistic to ``(params, seed mean, seeds)`` of each size (see the module docstring);
    None with fewer than 2 sizes."""
    pts = [(p, y, w) for p, y, w in points if w > 0 and y is not None]
    if len({p for p, _, _ in pts}) < 2:
        return None
    from scipy.optimize import least_squares

    x = np.log10([p for p, _, _ in pts])
    y = np.array([y for _, y, _ in pts], dtype=float)
    sw = np.sqrt(np.array([w for _, _, w in pts], dtype=float))

    def residuals(theta: np.ndarray) -> np.ndarray:
        top, slope, mid = theta
        return sw * (top / (1 + np.exp(-slope * (x - mid))) - y)

    lower = [1e-3, _SLOPE[0], x.min() - 2.0]
    upper = [1.0, _SLOPE[1], x.max() + 2.0]
    top0 = float(min(1.0, max(0.05, y.max())))
    best = None
    for mid0 in np.linspace(x.min() - 0.5, x.max() + 0.5, 7):
        for slope0 in (2.0, 8.0):
            res = least_squares(residuals, [top0, slope0, mid0], bounds=(lower, upper))
            if best is None or res.cost < best.cost:
                best = res
    top, slope, mid = (float(v) for v in best.x)
    crossing = None
    if top > target:
        crossing = float(10 ** (mid + math.log(target / (top - target)) / slope))
    return CurveFit(top, slope, mid, crossing)


def fmt_params(params: float | None) -> str:
    return "-" if params is None else f"{params / 1e6:.3g}M"


def suite_columns(candidates: list[dict[str, Any]]) -> tuple[list[str], list[str]]:
    """Suite names, and the short column headers (a prefix shared by all, like ``tabletop_``, dropped)."""
    suites = sorted({s for c in candidates for s in c["per_suite"]})
    prefix = os.path.commonprefix(suites) if len(suites) > 1 else ""
    prefix = prefix[: prefix.rfind("_") + 1] if "_" in prefix else ""
    return suites, [s[len(prefix) :] for s in suites]


def _same_budget(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-6 * max(a, b)


def _seed_offsets(n: int) -> np.ndarray:
    """Multipliers of a size's params that spread its ``n`` seed markers around its mean (log x); a
    lone seed sits beside it, not under it."""
    if n <= 1:
        return np.array([10**0.03])
    return 10 ** np.linspace(-0.035, 0.035, n)


def plot_scaling(rep: Any, path: Path) -> None:
    """Draw ``rep`` (a :class:`~capfloor.search.report.FloorReport`) to ``path``: see the module docstring."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cands = [c for c in rep.candidates if c["success"] is not None]
    main = rep.floor["budget"] if rep.floor is not None else min((c["budget"] for c in cands), default=1.0)
    fig, ax = plt.subplots(figsize=(7.6, 4.2), dpi=150)
    if cands:
        suites, headers = suite_columns(cands)
        at_main = sorted((c for c in cands if _same_budget(c["budget"], main)), key=lambda c: c["params"])
        if len(suites) > 1:
            _plot_suites(ax, at_main, suites, headers)
        _plot_budgets(ax, cands, main, len(suites))
        _plot_floor(ax, rep, np.array([c["params"] for c in cands], dtype=float))
    _label_axes(ax, rep)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _plot_suites(ax: Any, at_main: list[dict[str, Any]], suites: list[str], headers: list[str]) -> None:
    """Each suite's success over the sizes of the floor's budget, a faint line per suite."""
    for i, (su, label) in enumerate(zip(suites, headers, strict=True)):
        pts = [(c["params"], 100 * c["per_suite"][su]) for c in at_main if su in c["per_suite"]]
        if pts:
            ax.plot(*zip(*pts, strict=True), lw=0.9, alpha=0.45, color=f"C{i + 1}", label=label)


def _plot_budgets(ax: Any, cands: list[dict[str, Any]], main: float, n_suites: int) -> None:
    """One line of seed means per training budget: the floor's in black, the others dashed in colour."""
    budgets = sorted({c["budget"] for c in cands}, key=lambda b: (not _same_budget(b, main), b))
    for j, b in enumerate(budgets):
        cs = sorted((c for c in cands if _same_budget(c["budget"], b)), key=lambda c: c["params"])
        color = "k" if j == 0 else f"C{n_suites + j}"
        _plot_seeds(ax, cs, "0.35" if j == 0 else color, labelled=j == 0)
        bp = np.array([c["params"] for c in cs], dtype=float)
        bs = np.array([c["seed_mean"] for c in cs]) * 100
        blo = np.array([c["seed_interval"][0] for c in cs]) * 100
        bhi = np.array([c["seed_interval"][1] for c in cs]) * 100
        steps = cs[0]["steps"]
        at = f"{steps:,} steps" if steps is not None else f"{b:g}x budget"
        ax.errorbar(
            bp,
            bs,
            yerr=np.vstack([np.maximum(bs - blo, 0), np.maximum(bhi - bs, 0)]),  # (2, n)
            color=color,
            marker="o" if j == 0 else "s",
            ms=5,
            ls="-" if j == 0 else "--",
            lw=1.6,
            capsize=3,
            label=f"seed mean [95% CI], {at}",
            zorder=4,
        )


def _plot_floor(ax: Any, rep: Any, p: np.ndarray) -> None:
    """The reading aids over the sizes ``p``: the logistic fit, the floor's star and the bracket."""
    if rep.fit is not None:
        fit = CurveFit(**rep.fit)
        xs = np.logspace(math.log10(p.min()) - 0.1, math.log10(p.max()) + 0.1, 200)
        ax.plot(xs, 100 * fit(xs), ls="--", color="0.45", lw=1, label="logistic fit to seed means")
    if rep.floor is not None:
        f = rep.floor
        ax.plot(
            [f["params"]],
            [100 * f["seed_mean"]],
            marker="*",
            ms=16,
            color="gold",
            mec="k",
            zorder=5,
            label=f"floor {fmt_params(f['params'])}",
        )
    if rep.bracket is not None:
        ax.axvspan(
            rep.bracket["fail_params"],
            rep.bracket["floor_params"],
            color="C3",
            alpha=0.08,
            label="bracket",
        )


def _label_axes(ax: Any, rep: Any) -> None:
    """The target line, the log axis in millions of parameters, the title and the legend."""
    import matplotlib.ticker

    ax.axhline(100 * rep.target, color="C3", ls=":", lw=1.2, label=f"target {100 * rep.target:.0f}%")
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v / 1e6:.3g}M"))
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("total parameters")
    ax.set_ylabel("success rate (%)")
    kind = rep.floor_kind.replace("_", "-")
    on = "" if rep.tasks == rep.study else f" ({rep.tasks})"  # the default study is named after its task set
    # from the axes' left edge: centred over axes narrowed by the legend, a long title ran off the figure
    ax.set_title(
        f"{rep.study}: success over training seeds vs parameters{on}; floor {kind}", fontsize=10, loc="left"
    )
    ax.grid(True, which="both", alpha=0.25)
    handles, labels = ax.get_legend_handles_labels()
    order = sorted(range(len(labels)), key=lambda i: _legend_rank(labels[i]))
    ax.legend(
        [handles[i] for i in order],
        [labels[i] for i in order],
        fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        frameon=False,
    )


def _plot_seeds(ax: Any, cands: list[dict[str, Any]], color: str, labelled: bool) -> None:
    """Each training seed of ``cands`` as a small marker beside its size (hollow: stopped early); in the
    legend once (``labelled``), the other budgets' seeds known by their line's colour."""
    for full, label in ((True, "a training seed"), (False, "a training seed, stopped early")):
        pts = [
            (x, 100 * s["success"])
            for c in cands
            for x, s in zip(c["params"] * _seed_offsets(len(c["seed_rates"])), c["seed_rates"], strict=True)
            if s["full"] == full and s["success"] is not None
        ]
        if pts:
            ax.plot(
                *zip(*pts, strict=True),
                ls="none",
                marker="o",
                ms=4,
                mfc=color if full else "white",
                mec=color,
                mew=0.9,
                alpha=0.8,
                label=label if labelled else None,
                zorder=3,
            )


def _legend_rank(label: str) -> int:
    """The legend's order: the data, then the reading aids, then the per-suite lines."""
    for rank, start in enumerate(("seed mean", "a training seed", "logistic", "floor", "bracket", "target")):
        if label.startswith(start):
            return rank
    return 9
