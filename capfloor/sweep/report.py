"""The sweep's table: per variant, success with Wilson intervals, the seed band, and paired tests.

- **Success** of a variant: the mean over its seeds of the suite-mean success (the paper's "average"),
  with the Wilson 95% interval of all its rollouts pooled; per suite likewise.
- **Seed band**: the spread of the baseline's per-seed success (``min..max``; its half-width is the
  paper's "+-1-point training-seed band").
- **Paired difference**: the variant's rollouts against the baseline's on the same (task, init state),
  seed by seed (a variant's seed against the baseline's same seed, or the baseline's only seed), pooled;
  the difference with its 95% interval and McNemar's exact p-value (:mod:`capfloor.common.stats`).
- **Beyond the band**: whether ``|mean difference|`` exceeds the band's half-width (the paper's test
  of "what survives seed averaging"); unknown with one baseline seed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from capfloor.common.stats import paired_comparison, wilson_interval
from capfloor.sweep.config import SweepConfig, SweepPlan

__all__ = ["VariantRow", "SweepReport", "build_sweep_report", "report_sweep", "to_markdown"]


def _suite_mean(rollouts: list[tuple[str, str, int, bool]]) -> float:
    suites: dict[str, list[bool]] = {}
    for suite, _, _, ok in rollouts:
        suites.setdefault(suite, []).append(ok)
    return sum(sum(v) / len(v) for v in suites.values()) / len(suites) if suites else 0.0


@dataclass
class VariantRow:
    name: str
    paper: float | None
    paper_note: str
    seeds: list[int]
    per_seed: dict[int, float]
    success: float | None
    ci95: tuple[float, float] | None
    n: int
    per_suite: dict[str, dict[str, Any]]
    diff: dict[str, Any] | None = None
    beyond_band: bool | None = None
    pending: int = 0
    left_out: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "paper": self.paper,
            "paper_note": self.paper_note,
            "seeds": self.seeds,
            "per_seed": {str(k): v for k, v in self.per_seed.items()},
            "success": self.success,
            "ci95": list(self.ci95) if self.ci95 else None,
            "n": self.n,
            "per_suite": self.per_suite,
            "diff_vs_baseline": self.diff,
            "beyond_seed_band": self.beyond_band,
            "pending_evaluations": self.pending,
            "left_out": self.left_out,
        }


@dataclass
class SweepReport:
    name: str
    figure: str
    baseline: str
    band: tuple[float, float] | None
    rows: list[VariantRow] = field(default_factory=list)

    @property
    def band_half(self) -> float | None:
        return None if self.band is None else (self.band[1] - self.band[0]) / 2

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "figure": self.figure,
            "baseline": self.baseline,
            "seed_band": list(self.band) if self.band else None,
            "seed_band_half_width": self.band_half,
            "variants": [r.to_json() for r in self.rows],
        }


def _rollouts(results: dict[str, Any], keys: list[str]) -> list[tuple[str, str, int, bool]]:
    """(suite, task name, init, success) of the given evaluations (all their task sets)."""
    out = []
    for key in keys:
        res = results[key]
        for task, init, ok in res["rollouts"]:
            out.append((res["suites"][str(task)], res["names"][str(task)], int(init), bool(ok)))
    return out


def build_sweep_report(cfg: SweepConfig, plan: SweepPlan, results: dict[str, Any]) -> SweepReport:
    by: dict[tuple[str, int], list[str]] = {}
    pending: dict[str, int] = {}
    for ev in plan.evals:
        if ev.key in results:
            by.setdefault((ev.variant, ev.seed), []).append(ev.key)
        else:
            pending[ev.variant] = pending.get(ev.variant, 0) + 1
    seeded: dict[str, dict[int, list[tuple[str, str, int, bool]]]] = {}
    for (variant, seed), keys in by.items():
        seeded.setdefault(variant, {})[seed] = _rollouts(results, keys)
    base = seeded.get(cfg.baseline, {})
    base_rates = [_suite_mean(r) for r in base.values()]
    band = (min(base_rates), max(base_rates)) if len(base_rates) >= 2 else None
    report = SweepReport(cfg.name, cfg.figure, cfg.baseline, band)
    for variant in cfg.variants:
        runs = seeded.get(variant.name, {})
        every = [r for rs in runs.values() for r in rs]
        per_seed = {s: _suite_mean(r) for s, r in sorted(runs.items())}
        suites: dict[str, list[bool]] = {}
        for suite, _, _, ok in every:
            suites.setdefault(suite, []).append(ok)
        per_suite = {
            s: {
                "successes": sum(v),
                "n": len(v),
                "success": sum(v) / len(v),
                "ci95": list(wilson_interval(sum(v), len(v))),
            }
            for s, v in suites.items()
        }
        k = sum(r[3] for r in every)
        row = VariantRow(
            variant.name,
            variant.paper,
            variant.paper_note,
            sorted(runs),
            per_seed,
            sum(per_seed.values()) / len(per_seed) if per_seed else None,
            wilson_interval(k, len(every)) if every else None,
            len(every),
            per_suite,
            pending=pending.get(variant.name, 0),
            left_out={
                task: why
                for seed in runs
                for key in by[(variant.name, seed)]
                for task, why in results[key].get("left_out", {}).items()
            },
        )
        if variant.compare and variant.name != cfg.baseline and runs and base:
            a, b = [], []
            for seed, rollouts in runs.items():
                partner = base.get(seed) or (next(iter(base.values())) if len(base) == 1 else None)
                if partner is None:
                    continue
                theirs = {(name, init): ok for _, name, init, ok in partner}
                for _, name, init, ok in rollouts:
                    if (name, init) in theirs:
                        a.append(ok)
                        b.append(theirs[(name, init)])
            if a:
                cmp = paired_comparison(a, b)
                mean_diff = row.success - sum(base_rates) / len(base_rates)
                row.diff = {**cmp.to_json(), "mean_diff": mean_diff}
                if report.band_half is not None:
                    row.beyond_band = abs(mean_diff) > report.band_half
        report.rows.append(row)
    return report


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _ci(ci) -> str:
    return "" if not ci else f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _cells(report: SweepReport, row: VariantRow) -> list[str]:
    suites = sorted({s for r in report.rows for s in r.per_suite})
    diff = row.diff
    cells = [
        row.name,
        "-" if row.paper is None else f"{row.paper:g}" + (f" ({row.paper_note})" if row.paper_note else ""),
        f"{_pct(row.success)} {_ci(row.ci95)}".strip() + (f" n={row.n}" if row.n else ""),
        " ".join(f"{_pct(v)}" for v in row.per_seed.values()) or "-",
    ]
    cells += [
        f"{_pct(row.per_suite[s]['success'])} {_ci(row.per_suite[s]['ci95'])}" if s in row.per_suite else "-"
        for s in suites
    ]
    if diff is None:
        cells += ["-", "-", "-"]
    else:
        cells += [
            f"{100 * diff['mean_diff']:+.1f} (paired {100 * diff['diff']:+.1f} {_ci(diff['ci95'])})",
            f"{diff['p_value']:.3g}",
            {None: "n/a", True: "yes", False: "no"}[row.beyond_band],
        ]
    if row.pending:
        cells[2] += f" ({row.pending} evals pending)"
    return cells


def _header(report: SweepReport) -> list[str]:
    suites = sorted({s for r in report.rows for s in r.per_suite})
    return [
        "variant",
        "paper",
        "success % [95% CI]",
        "per seed",
        *suites,
        "diff vs baseline (pts)",
        "McNemar p",
        "beyond band",
    ]


def to_markdown(report: SweepReport) -> str:
    band = (
        "one baseline seed: no band"
        if report.band is None
        else f"{_pct(report.band[0])}..{_pct(report.band[1])} (+-{100 * report.band_half:.2f} pts)"
    )
    lines = [
        f"# {report.name}",
        "",
        f"Reproduces: {report.figure}. Baseline: {report.baseline}. Seed band of the baseline: {band}.",
        "",
    ]
    head = _header(report)
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for row in report.rows:
        lines.append("| " + " | ".join(_cells(report, row)) + " |")
    for row in report.rows:
        if row.left_out:
            lines.append(
                f"\n{row.name}: left out {len(row.left_out)} task(s): "
                + "; ".join(f"{task} ({why})" for task, why in sorted(row.left_out.items()))
            )
    lines += [
        "",
        "Success: mean over seeds of the suite-mean success; CI: Wilson 95% of the pooled rollouts. "
        "Paired: the same (task, init) rollouts of the baseline; CI: 95% Wald on paired differences; "
        "p: McNemar's exact test.",
    ]
    return "\n".join(lines) + "\n"


def _plot(report: SweepReport, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in report.rows if r.success is not None]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.7 * len(rows) + 2), 3.6))
    xs = range(len(rows))
    ys = [100 * r.success for r in rows]
    lo = [100 * (r.success - r.ci95[0]) for r in rows]
    hi = [100 * (r.ci95[1] - r.success) for r in rows]
    ax.bar(
        xs,
        ys,
        yerr=[lo, hi],
        capsize=3,
        color=["tab:orange" if r.name == report.baseline else "tab:blue" for r in rows],
    )
    paper = [(i, r.paper) for i, r in zip(xs, rows, strict=True) if r.paper is not None and r.paper > 1]
    if paper:
        ax.scatter(
            [p[0] for p in paper],
            [p[1] for p in paper],
            marker="_",
            s=300,
            color="k",
            label="paper",
            zorder=3,
        )
        ax.legend(loc="lower right")
    if report.band is not None:
        ax.axhspan(100 * report.band[0], 100 * report.band[1], color="tab:orange", alpha=0.2)
    ax.set_xticks(list(xs), [r.name for r in rows], rotation=45, ha="right")
    ax.set_ylabel("success % (Wilson 95%)")
    ax.set_title(report.name)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report_sweep(run_dir: Path, storage: str | None = None, console: Any = None) -> SweepReport:
    """Build the report of ``run_dir``, print it, write ``report/sweep.md|json|png``."""
    from capfloor.sweep.runner import load_sweep_results

    cfg, plan, results = load_sweep_results(run_dir, storage)
    report = build_sweep_report(cfg, plan, results)
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.md").write_text(to_markdown(report))
    (out / "sweep.json").write_text(json.dumps(report.to_json(), indent=1) + "\n")
    if any(r.success is not None for r in report.rows):
        _plot(report, out / "sweep.png")
    if console is not None:
        from rich.table import Table

        table = Table(*_header(report), title=f"{report.name}: {report.figure}")
        for row in report.rows:
            table.add_row(*_cells(report, row))
        console.print(table)
        console.print(to_markdown(report).splitlines()[2])
        console.print(f"wrote {out / 'sweep.md'}")
    return report
