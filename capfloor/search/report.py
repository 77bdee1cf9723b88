"""The floor report of a search: a table of every candidate, the floor and its bracket, a fitted curve.

``capfloor report RUN_DIR`` (also printed at the end of ``capfloor search``) reads the study from the
run directory's storage and writes ``report/floor.md``, ``report/floor.json`` and
``report/scaling.png`` (success vs log-params like the paper's scaling figure: overall and per-suite
lines, the target, the floor marker and interval bars; one overall curve per training budget).

Each also says the floor's kind (``floor_kind``): ``budget_bound`` when the largest failure below
the floor passes once retrained at ``decision.budget_check`` x the steps, ``capacity_bound`` when it
still fails, ``unchecked`` when the check is off or could not run, with both results; and each
training seed's success at the floor and at the largest failure, flagged when the seeds spread wider
than the indifference zone (``2 x decision.indifference``).

The curve is a three-parameter logistic in ``x = log10(params)``,
``success(x) = top * sigmoid(slope * (x - mid))``, fitted by binomial maximum likelihood over all
finished trials' rollouts; its target crossing ``x*`` solves ``success(x*) = target``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.common.stats import wilson_interval
from capfloor.configs.study import StudyConfig, study_from_dict
from capfloor.search.backend import make_backend
from capfloor.search.decision import FloorState, Group, TrialRecord, decide_floor, plan, same_budget
from capfloor.search.multiknob import decoupled_knobs, multiknob_state
from capfloor.search.storage import ATTR_BACKEND, records_from_study

__all__ = ["CurveFit", "FloorReport", "fit_curve", "build_report", "write_report", "print_report"]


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


def fit_curve(points: list[tuple[float, int, int]], target: float) -> CurveFit | None:
    """Fit the logistic to ``(params, successes, rollouts)``; None with fewer than 2 sizes."""
    pts = [(p, k, n) for p, k, n in points if n > 0]
    if len({p for p, _, _ in pts}) < 2:
        return None
    from scipy.optimize import minimize

    x = np.log10([p for p, _, _ in pts])
    k = np.array([k for _, k, _ in pts], dtype=float)
    n = np.array([n for _, _, n in pts], dtype=float)

    def unpack(theta: np.ndarray) -> tuple[float, float, float]:
        top = 1 / (1 + math.exp(-theta[0]))
        return top, math.exp(theta[1]), theta[2]

    def nll(theta: np.ndarray) -> float:
        top, slope, mid = unpack(theta)
        p = np.clip(top / (1 + np.exp(-slope * (x - mid))), 1e-9, 1 - 1e-9)
        return float(-(k * np.log(p) + (n - k) * np.log(1 - p)).sum())

    best = None
    for mid0 in np.linspace(x.min() - 0.5, x.max(), 6):
        res = minimize(
            nll, np.array([3.0, math.log(4.0), mid0]), method="Nelder-Mead", options={"maxiter": 4000}
        )
        if best is None or res.fun < best.fun:
            best = res
    top, slope, mid = unpack(best.x)
    crossing = None
    if top > target:
        crossing = float(10 ** (mid + math.log(target / (top - target)) / slope))
    return CurveFit(top, slope, mid, crossing)


@dataclass
class FloorReport:
    """Everything ``floor.json`` holds."""

    study: str
    tasks: str
    target: float
    status: str
    floor: dict[str, Any] | None
    bracket: dict[str, Any] | None
    fit: dict[str, Any] | None
    candidates: list[dict[str, Any]] = field(default_factory=list)
    trainings: int = 0
    rollouts: int = 0
    floor_kind: str = "unchecked"
    budget_check: dict[str, Any] | None = None
    seed_spread: dict[str, Any] | None = None
    budgets: list[dict[str, Any]] = field(default_factory=list)
    multiknob: dict[str, Any] | None = None  # MultiKnobState.summary(), where the space has decoupled knobs
    latency: dict[str, Any] | None = None  # capfloor.deploy.bench.floor_latency of the floor, once measured


def _role(g: Group, state: FloorState) -> str:
    """What a candidate is to the decision, in the bracket of its own budget."""
    level = next((lv for lv in state.levels if same_budget(lv.budget, g.budget)), None)
    final = level is state or level is None
    suffix = "" if final or len(state.levels) < 2 else f" at {level.budget:g}x"
    if level is not None and level.floor is g:
        return ("FLOOR" if state.done else "best so far") + suffix if final else "floor" + suffix
    for lv in state.levels:
        if lv.check is g:
            return f"budget check {g.status}"
    if level is not None and level.lo is g:
        return "largest fail below" + suffix
    if level is not None and g.status == "pass" and level.lo is not None and g.params < level.lo.params:
        return "pass (below a fail: ignored)"
    return g.status


def _group_row(g: Group, state: FloorState) -> dict[str, Any]:
    k = sum(r.successes for r in g.records)
    n = sum(r.rollouts for r in g.records)
    low, high = wilson_interval(k, n)
    suites: dict[str, list[int]] = {}
    for r in g.records:
        for s, (sk, sn) in r.per_suite.items():
            acc = suites.setdefault(s, [0, 0])
            acc[0] += sk
            acc[1] += sn
    role = _role(g, state)
    return {
        "knobs": g.knobs,
        "params": g.params,
        "vision_params": g.records[0].vision_params,
        "head_params": g.records[0].head_params,
        "success": k / n if n else None,
        "success_low": low,
        "success_high": high,
        "seed_success": [r.success for r in g.records],
        "budget": g.budget,
        "steps": g.records[0].steps,
        "per_suite": {s: sk / sn for s, (sk, sn) in suites.items() if sn},
        "rollouts": n,
        "seeds": len(g.records),
        "confirmed": g.confirmed,
        "status": role,
        "trials": [r.number for r in g.records],
        "stopped_by": sorted({r.rule for r in g.records if r.rule}),
    }


def build_report(
    cfg: StudyConfig, records: list[TrialRecord], params_of: Callable[[float], int] | None = None
) -> FloorReport:
    """Assemble the report from a study's trial records. With ``params_of`` (the study backend's
    width -> parameters) the status is the planner's, which knows a search the trial budget stopped."""
    state = plan(records, cfg, params_of)[2] if params_of is not None else decide_floor(records, cfg)
    groups = state.all_groups or state.groups
    rows = [_group_row(g, state) for g in groups]
    finished = [r for r in records if r.state == "complete" and r.rollouts]
    # The fit is the scaling curve at the floor's budget: other budgets lie on other curves.
    at = [r for r in finished if same_budget(r.budget, state.budget)]
    fit = fit_curve([(r.params, r.successes, r.rollouts) for r in at], cfg.target)
    floor = state.floor
    floor_row = next((row for row, g in zip(rows, groups, strict=True) if g is floor), None)
    lo_row = next((row for row, g in zip(rows, groups, strict=True) if g is state.lo), None)
    check_row = next((row for row, g in zip(rows, groups, strict=True) if g is state.check), None)
    bracket = None
    if floor is not None and state.lo is not None:
        bracket = {
            "fail_params": state.lo.params,
            "floor_params": floor.params,
            "ratio": floor.params / state.lo.params,
        }
    active = any(r.state in ("running", "waiting") for r in records)
    if state.done:
        status = state.reason
    elif state.reason == "trial budget spent" and not active:
        status = "stopped: trial budget spent (raise decision.max_trainings, or --trials, and rerun to go on)"
    else:
        status = f"unfinished ({state.reason})" if floor is not None else "no floor yet"
    return FloorReport(
        study=cfg.name,
        tasks=cfg.tasks,
        target=cfg.target,
        status=status,
        floor=floor_row,
        bracket=bracket,
        fit=asdict(fit) if fit is not None else None,
        candidates=rows,
        trainings=len(finished),
        rollouts=sum(r.rollouts for r in finished),
        floor_kind=state.kind,
        budget_check=_budget_check(state, cfg, lo_row, check_row),
        seed_spread=_seed_spread(cfg, floor_row, lo_row),
        budgets=[
            {
                "budget": lv.budget,
                "steps": _steps_at(records, lv.budget),
                "floor_params": lv.floor.params if lv.floor is not None else None,
                "fail_params": lv.lo.params if lv.lo is not None else None,
            }
            for lv in state.levels
        ],
        multiknob=multiknob_state(records, cfg).summary() if decoupled_knobs(cfg.space) else None,
    )


def _steps_at(records: list[TrialRecord], budget: float) -> int | None:
    return next((r.steps for r in records if same_budget(r.budget, budget) and r.steps is not None), None)


def _budget_check(
    state: FloorState, cfg: StudyConfig, lo_row: dict | None, check_row: dict | None
) -> dict[str, Any] | None:
    """Both results of the budget check: the largest failure at the floor's budget and at the larger one."""
    if cfg.decision.budget_check == 0:
        reason = "off (decision.budget_check: 0)"
    elif state.lo is None:
        reason = "nothing below the floor to retrain" if state.floor is not None else "no candidate yet"
    elif state.check_budget is None:
        reason = "the bracket is not closed"
    elif state.kind == "unchecked":
        reason = "not finished" + (f" ({state.reason})" if state.reason != "budget check" else "")
    else:
        reason = None
    return {
        "multiple": cfg.decision.budget_check,
        "budget": state.budget,
        "check_budget": state.check_budget,
        "not_run": reason,
        "fail": lo_row,
        "check": check_row,
    }


def _seed_spread(cfg: StudyConfig, floor_row: dict | None, lo_row: dict | None) -> dict[str, Any]:
    """Each training seed's success at the floor and the largest failure; a spread wider than the
    indifference zone (``target +- indifference``) means one seed can decide the floor."""
    zone = 2 * cfg.decision.indifference
    out: dict[str, Any] = {"zone": zone}
    for name, row in (("floor", floor_row), ("largest_fail", lo_row)):
        seeds = [s for s in (row or {}).get("seed_success", []) if s is not None]
        spread = max(seeds) - min(seeds) if len(seeds) > 1 else 0.0
        out[name] = {"seed_success": seeds, "spread": spread, "wider_than_zone": spread > zone}
    return out


def _m(params: float | None) -> str:
    return "-" if params is None else f"{params / 1e6:.3g}M"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _floor_line(rep: FloorReport) -> str:
    if rep.floor is None:
        return f"no candidate meets the target {rep.target:.0%} ({rep.status})"
    f = rep.floor
    at = f" at {f['steps']:,} steps" if f.get("steps") is not None else ""
    line = (
        f"floor {_m(f['params'])} params{at}: success {_pct(f['success'])}% "
        f"[{_pct(f['success_low'])}, {_pct(f['success_high'])}] "
        f"over {f['rollouts']} rollouts, {f['seeds']} seed(s)"
    )
    if rep.bracket is not None:
        line += (
            f"; largest failing below: {_m(rep.bracket['fail_params'])} (ratio {rep.bracket['ratio']:.2f})"
        )
    if rep.fit is not None and rep.fit.get("crossing_params"):
        line += f"; fitted curve crosses {rep.target:.0%} at {_m(rep.fit['crossing_params'])}"
    return line


def _result(row: dict | None) -> str:
    if row is None:
        return "-"
    seeds = ", ".join(_pct(s) for s in row["seed_success"])
    return (
        f"{_pct(row['success'])}% [{_pct(row['success_low'])}, {_pct(row['success_high'])}] "
        f"at {row['steps'] or 0:,} steps ({row['seeds']} seed(s): {seeds})"
    )


def _kind_line(rep: FloorReport) -> str:
    """The floor's kind, with the evidence: both results of the budget check."""
    bc = rep.budget_check or {}
    fail, check = bc.get("fail"), bc.get("check")
    which = "the largest failure below it" if rep.floor is not None else "the largest candidate"
    what = "floor kind" if rep.floor is not None else "no floor"
    if rep.floor_kind == "budget_bound":
        moves = "the floor moves" if rep.floor is not None else "the target is in reach"
        return (
            f"{what}: budget-bound: {which}, {_m(fail['params'])}, scored "
            f"{_result(fail)} and passes at {bc['multiple']:g}x the steps: {_result(check)}; "
            f"{moves} with the training budget"
        )
    if rep.floor_kind == "capacity_bound":
        return (
            f"{what}: capacity-bound up to {bc['multiple']:g}x the steps: {which}, "
            f"{_m(fail['params'])}, scored {_result(fail)} and still fails at {bc['multiple']:g}x: "
            f"{_result(check)}"
        )
    what = "floor kind" if rep.floor is not None else "no floor"
    return f"{what}: unchecked (budget check {bc.get('not_run') or 'not run'})"


def _seed_lines(rep: FloorReport) -> list[str]:
    sp = rep.seed_spread or {}
    lines = []
    if len(rep.budgets) > 1:
        lines.append(
            "floor by training budget: "
            + "; ".join(f"{b['steps']:,} steps {_m(b['floor_params'])}" for b in rep.budgets if b["steps"])
        )
    for name, label in (("floor", "at the floor"), ("largest_fail", "at the largest failure")):
        info = sp.get(name)
        if not info or not info["seed_success"]:
            continue
        line = f"training seeds {label}: " + ", ".join(f"{_pct(s)}%" for s in info["seed_success"])
        if info["wider_than_zone"]:
            line += (
                f" (spread {_pct(info['spread'])} points, WIDER than the indifference zone of "
                f"{_pct(sp['zone'])}: one seed can move this result across the target)"
            )
        lines.append(line)
    return lines


def _suites(rep: FloorReport) -> tuple[list[str], list[str]]:
    """Suite names, and the short column headers (a prefix shared by all, like ``tabletop_``, dropped)."""
    suites = sorted({s for c in rep.candidates for s in c["per_suite"]})
    prefix = os.path.commonprefix(suites) if len(suites) > 1 else ""
    prefix = prefix[: prefix.rfind("_") + 1] if "_" in prefix else ""
    return suites, [s[len(prefix) :] for s in suites]


def to_markdown(rep: FloorReport) -> str:
    suites, headers = _suites(rep)
    lines = [
        f"# Capacity floor: {rep.study} ({rep.tasks}, target {rep.target:.0%})",
        "",
        f"**{_floor_line(rep)}**",
        "",
        f"**{_kind_line(rep)}**",
        "",
        *[f"- {line}" for line in _seed_lines(rep)],
        *[f"- {line}" for line in (rep.multiknob or {}).get("lines", [])],
        *[f"- {line}" for line in _latency_lines(rep)],
        "",
        f"Status: {rep.status}. {rep.trainings} trainings, {rep.rollouts} rollouts.",
        "",
        "| params | vision / head | steps | success % [95% CI] | "
        + " | ".join(headers)
        + " | rollouts | seeds | status |",
        "|---" * (7 + len(suites)) + "|",
    ]
    for c in rep.candidates:
        split = f"{_m(c['vision_params'])} / {_m(c['head_params'])}"
        ci = f"{_pct(c['success'])} [{_pct(c['success_low'])}, {_pct(c['success_high'])}]"
        per = " | ".join(_pct(c["per_suite"].get(s)) for s in suites)
        steps = "-" if c["steps"] is None else str(c["steps"])
        lines.append(
            f"| {_m(c['params'])} | {split} | {steps} | {ci} | {per} | {c['rollouts']} | {c['seeds']} "
            f"| {c['status']} |"
        )
    lines += ["", "![scaling](scaling.png)", ""]
    return "\n".join(lines)


def print_report(rep: FloorReport, console: Any = None) -> None:
    """The candidate table and the floor line, on the terminal."""
    from rich.console import Console
    from rich.table import Table

    console = console or Console()
    if not console.is_terminal:  # a log file or pipe: no reason to wrap at 80 columns
        console.width = max(console.width, 160)
    suites, headers = _suites(rep)
    table = Table(title=f"{rep.study}: target {rep.target:.0%} on {rep.tasks} (success in %)")
    for col in [
        "params",
        "vision/head",
        "steps",
        "success [95% CI]",
        *headers,
        "rollouts",
        "seeds",
        "status",
    ]:
        table.add_column(col, justify="left" if col == "status" else "right")
    for c in rep.candidates:
        style = (
            "bold green"
            if c["status"] in ("FLOOR", "best so far")
            else ("red" if "fail" in c["status"] else None)
        )
        table.add_row(
            _m(c["params"]),
            f"{_m(c['vision_params'])}/{_m(c['head_params'])}",
            "-" if c["steps"] is None else str(c["steps"]),
            f"{_pct(c['success'])} [{_pct(c['success_low'])}, {_pct(c['success_high'])}]",
            *[_pct(c["per_suite"].get(s)) for s in suites],
            str(c["rollouts"]),
            str(c["seeds"]),
            c["status"],
            style=style,
        )
    console.print(table)
    console.print(_floor_line(rep))
    console.print(_kind_line(rep), style="bold")
    for line in _seed_lines(rep):
        console.print(line, style="yellow" if "WIDER" in line else None)
    for line in (rep.multiknob or {}).get("lines", []):
        console.print(line, style="bold")
    for line in _latency_lines(rep):
        console.print(line)


def plot_scaling(rep: FloorReport, path: Path) -> None:
    """Success vs params (log x): overall and per-suite lines, target, floor marker, interval bars, fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    cands = [c for c in rep.candidates if c["success"] is not None]
    main = rep.floor["budget"] if rep.floor is not None else min((c["budget"] for c in cands), default=1.0)
    fig, ax = plt.subplots(figsize=(7.6, 4.0), dpi=150)
    if cands:
        p = np.array([c["params"] for c in cands], dtype=float)
        suites, headers = _suites(rep)
        at_main = [c for c in cands if same_budget(c["budget"], main)]
        if len(suites) > 1:
            for i, (su, label) in enumerate(zip(suites, headers, strict=True)):
                pts = [(c["params"], 100 * c["per_suite"][su]) for c in at_main if su in c["per_suite"]]
                if pts:
                    ax.plot(
                        *zip(*pts, strict=True), marker=".", lw=1, alpha=0.6, color=f"C{i + 1}", label=label
                    )
        # One overall curve per training budget: the floor's in black, the others dashed in their colour.
        budgets = sorted({c["budget"] for c in cands}, key=lambda b: (not same_budget(b, main), b))
        for j, b in enumerate(budgets):
            cs = sorted((c for c in cands if same_budget(c["budget"], b)), key=lambda c: c["params"])
            bp = np.array([c["params"] for c in cs], dtype=float)
            bs = np.array([c["success"] for c in cs]) * 100
            blo = np.array([c["success_low"] for c in cs]) * 100
            bhi = np.array([c["success_high"] for c in cs]) * 100
            steps = cs[0]["steps"]
            label = f"overall, {steps:,} steps" if steps is not None else f"overall, {b:g}x budget"
            ax.errorbar(
                bp,
                bs,
                yerr=np.vstack([np.maximum(bs - blo, 0), np.maximum(bhi - bs, 0)]),  # (2, n)
                color="k" if j == 0 else f"C{len(suites) + j}",
                marker="o" if j == 0 else "s",
                ls="-" if j == 0 else "--",
                lw=1.8,
                capsize=3,
                label=label,
            )
        if rep.fit is not None:
            fit = CurveFit(**rep.fit)
            xs = np.logspace(math.log10(p.min()) - 0.1, math.log10(p.max()) + 0.1, 200)
            ax.plot(xs, 100 * fit(xs), ls="--", color="0.4", lw=1, label="logistic fit")
        if rep.floor is not None:
            f = rep.floor
            ax.plot(
                [f["params"]],
                [100 * f["success"]],
                marker="*",
                ms=16,
                color="gold",
                mec="k",
                zorder=5,
                label=f"floor {_m(f['params'])}",
            )
        if rep.bracket is not None:
            ax.axvspan(
                rep.bracket["fail_params"],
                rep.bracket["floor_params"],
                color="C3",
                alpha=0.08,
                label="bracket",
            )
    ax.axhline(100 * rep.target, color="C3", ls=":", lw=1.2, label=f"target {100 * rep.target:.0f}%")
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 3.0, 5.0)))
    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v / 1e6:.3g}M"))
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("total parameters")
    ax.set_ylabel("success rate (%)")
    kind = rep.floor_kind.replace("_", "-")
    on = "" if rep.tasks == rep.study else f" ({rep.tasks})"  # the default study is named after its task set
    ax.set_title(f"{rep.study}: success vs parameters{on}; floor {kind}", fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(rep: FloorReport, run_dir: Path) -> Path:
    """Write ``report/floor.md``, ``floor.json`` and ``scaling.png``; returns the report dir."""
    out = Path(run_dir) / "report"
    out.mkdir(parents=True, exist_ok=True)
    (out / "floor.json").write_text(json.dumps(asdict(rep), indent=1))
    (out / "floor.md").write_text(to_markdown(rep))
    plot_scaling(rep, out / "scaling.png")
    return out


def load_run(
    run_dir: Path, storage: str | None = None, with_backend: bool = False
) -> tuple[StudyConfig, list[TrialRecord]] | tuple[StudyConfig, list[TrialRecord], dict[str, Any]]:
    """The study config and trial records of a run directory (or of ``storage`` for a remote study);
    ``with_backend``: also the backend spec the search stored."""
    import optuna

    from capfloor.common.storage import open_storage

    run_dir = Path(run_dir)
    cfg_path = run_dir / "study.json"
    if not cfg_path.is_file():
        raise CapfloorError(
            f"{run_dir} is not a search run directory (no study.json; run capfloor search first)"
        )
    cfg = study_from_dict(json.loads(cfg_path.read_text()), source=str(cfg_path))
    if storage is None and not (run_dir / "study.journal").exists():
        raise CapfloorError(
            f"{run_dir} has no study.journal (pass --storage URL for a database-backed study)"
        )
    study = optuna.load_study(study_name=cfg.name, storage=open_storage(storage, run_dir))
    if with_backend:
        return cfg, records_from_study(study), study.user_attrs.get(ATTR_BACKEND, {"kind": "train_eval"})
    return cfg, records_from_study(study)


def _latency_lines(rep: FloorReport) -> list[str]:
    """The floor's deployment cost, from ``floor/latency.json`` (written when the search stopped)."""
    lat = rep.latency
    if not lat:
        return []
    ms = lat["ms_per_control_step"]
    cells = ", ".join(
        f"{runtime} {' / '.join(f'{ms[runtime][n]:.2f}' for n in sorted(ms[runtime]))} ms"
        for runtime in sorted(ms)
    )
    threads = "/".join(sorted(next(iter(ms.values()))))
    return [
        f"latency per control step at {threads} threads: {cells} (load {lat['load_avg_before']:.1f}); "
        f"ONNX export: {lat['onnx_export']}"
    ]


def report_run(run_dir: Path, storage: str | None = None, console: Any = None) -> FloorReport:
    """``capfloor report RUN_DIR``: print the table and write the report files."""
    cfg, records, backend_spec = load_run(run_dir, storage, with_backend=True)
    backends: list = []

    def params_of(width: float) -> int:  # built on first use: the planner rarely needs it
        if not backends:
            backends.append(make_backend(cfg, backend_spec))
        return backends[0].describe({"width": width}).params

    try:
        rep = build_report(cfg, records, params_of)
    except CapfloorError:  # the study's simulator is not installed here: the status without the planner
        rep = build_report(cfg, records)
    from capfloor.search.entry import floor_checkpoint, floor_latency_of

    # shown only for the floor named now: a resumed search may have moved it since the measurement
    rep.latency = floor_latency_of(run_dir, floor_checkpoint(records, cfg, run_dir))
    out = write_report(rep, run_dir)
    print_report(rep, console)
    if console is not None:
        console.print(f"report written to {out}")
    return rep
