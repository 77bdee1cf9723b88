"""The floor report of a search: each size's training seeds, the floor in seed terms, a fitted curve.

``capfloor report RUN_DIR`` (also printed at the end of ``capfloor search``) reads the study from the
run directory's storage and writes ``report/floor.md``, ``report/floor.json`` and
``report/scaling.png``: this module assembles the report (:class:`FloorReport`, also ``floor.json``),
:mod:`capfloor.search.report_text` words it (``floor.md``, the terminal's table) and
:mod:`capfloor.search.report_plot` draws it (each seed beside its size's seed mean and interval, the
logistic fitted to the seed means).

The floor is the smallest size whose success averaged over training seeds meets the target (decided
by the seed-level test, :class:`~capfloor.search.statistics.SeedTest`). Per size the report shows
each training seed's success and rollouts (a seed stopped early by the rollout test, and how far its
``extend`` trial took it), the seed mean with its seed-aware 95% interval (each seed's variance the
between-seed SD squared plus its own rollouts' binomial variance), the between-seed SD measured on
the size's fully evaluated seeds beside the one the test assumed, and the share of seeds that reach
the target on their own. At the top it pools the measured SD over the sizes of the floor's budget
and flags it when it exceeds the assumed one: the error rates the study promises (``decision.alpha``,
``decision.beta``) hold at the assumed SD.

Each also says the floor's kind (``floor_kind``): ``budget_bound`` when the largest failure below
the floor passes once retrained at ``decision.budget_check`` x the steps, ``capacity_bound`` when it
still fails, ``unchecked`` when the check is off or could not run, with both results; and each
training seed's success at the floor and at the largest failure, flagged when the seeds spread wider
than the indifference zone (``2 x decision.indifference``).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from capfloor.common.errors import CapfloorError
from capfloor.common.stats import wilson_interval
from capfloor.configs.study import StudyConfig, study_from_dict
from capfloor.search.backend import make_backend
from capfloor.search.decision import FloorState, decide_floor, plan
from capfloor.search.multiknob import decoupled_knobs, multiknob_state
from capfloor.search.records import TrialRecord, same_budget
from capfloor.search.report_plot import CurveFit, fit_curve, plot_scaling
from capfloor.search.report_tasks import seed_mean_per_task, task_table
from capfloor.search.report_text import print_report, to_markdown
from capfloor.search.seeds import Group, assumed_seed_sd, seed_test
from capfloor.search.statistics import measured_seed_sd, zone
from capfloor.search.storage import ATTR_BACKEND, records_from_study

__all__ = [
    "CurveFit",
    "FloorReport",
    "fit_curve",
    "floor_size",
    "build_report",
    "write_report",
    "print_report",
    "to_markdown",
]


@dataclass
class FloorReport:
    """Everything ``floor.json`` holds. ``candidates``: one row per size and budget (:func:`_group_row`);
    ``seed_sd``: the between-seed SD at the floor's budget, measured and assumed (:func:`_seed_sd`)."""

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
    size: dict[str, Any] | None = None  # the floor's parameters and file sizes (:func:`floor_size`)
    int8: dict[str, Any] | None = None  # capfloor.search.floor_int8: the floor's int8 closed-loop success
    rule: str = "seeds"  # decision.rule: how a size was decided
    per_task: dict[str, Any] | None = None  # capfloor.search.report_tasks.task_table at the floor's budget
    seed_sd: dict[str, Any] | None = None
    lerobot_export: str | None = None  # the floor as a lerobot pretrained_model (search/floor_lerobot.py)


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


def _group_row(
    g: Group, state: FloorState, cfg: StudyConfig, records: Sequence[TrialRecord]
) -> dict[str, Any]:
    """One size at one budget, as ``floor.json`` holds it.

    ``success`` [``success_low``, ``success_high``] is the estimate the decision used: the seed mean
    and its seed-aware interval (under ``decision.rule: pooled``, the pooled rate and its Wilson
    interval). Whatever the rule: ``seed_rates`` (each seed's fullest evaluation, and
    ``stopped_early_at``, the rollouts of its first evaluation where an ``extend`` trial ran the rest),
    ``seed_mean``, ``seed_interval``, ``seed_sd_measured`` (None under two fully evaluated seeds),
    ``seed_sd_assumed`` and ``seed_sd_used`` (the assumed one updated with the study's seeds, which
    ``seed_interval`` and the decision use), ``pass_fraction``, ``decided``; ``pooled_success`` and
    ``pooled_interval`` for comparison only. ``per_suite`` and ``per_task`` are each suite's and each
    task's mean over seeds.
    """
    # The interval at the SD the decision used: the assumed one updated with the study's seeds.
    assumed = assumed_seed_sd(cfg, g.records[0].steps)
    used = g.seed_sd if cfg.decision.rule == "seeds" else assumed
    test = dataclasses.replace(seed_test(cfg, g.records[0].steps), seed_sd=used)
    rates = g.rates
    seed_mean, seed_low, seed_high = test.interval(rates)
    k = sum(r.successes for r in g.records)
    n = sum(r.rollouts for r in g.records)
    suites: dict[str, list[float]] = {}
    for r in g.records:
        for s, (sk, sn) in r.per_suite.items():
            if sn:
                suites.setdefault(s, []).append(sk / sn)
    return {
        "knobs": g.knobs,
        "params": g.params,
        "vision_params": g.records[0].vision_params,
        "head_params": g.records[0].head_params,
        "success": g.mean,
        "success_low": g.low,
        "success_high": g.high,
        "seed_success": [r.success for r in g.records],
        "seed_rates": [_seed_row(r, s.full, records) for r, s in zip(g.records, rates, strict=True)],
        "seed_mean": seed_mean,
        "seed_interval": [seed_low, seed_high],
        "seed_sd_measured": g.seed_sd_measured,
        "seed_sd_assumed": assumed,
        "seed_sd_used": used,
        "pass_fraction": g.pass_fraction,
        "decided": g.decided,
        "pooled_success": k / n if n else None,
        "pooled_interval": list(wilson_interval(k, n)),
        "budget": g.budget,
        "steps": g.records[0].steps,
        "per_suite": {s: float(np.mean(v)) for s, v in suites.items()},
        "per_task": seed_mean_per_task(g.records),
        "rollouts": n,
        "seeds": len(g.records),
        "confirmed": g.confirmed,
        "status": _role(g, state),
        "trials": sorted(x.number for r in g.records for x in _evaluations(r, records)),
        "stopped_by": sorted({r.rule for r in g.records if r.rule}),
    }


def _evaluations(r: TrialRecord, records: Sequence[TrialRecord]) -> list[TrialRecord]:
    """The finished evaluations of ``r``'s training: itself, and the one an ``extend`` trial took further."""
    if r.key is None:
        return [r]
    return [x for x in records if x.key == r.key and x.state == "complete"]


def _seed_row(r: TrialRecord, full: bool, records: Sequence[TrialRecord]) -> dict[str, Any]:
    """One training seed's fullest evaluation; ``stopped_early_at``: the rollouts of an earlier one of
    the same training, stopped early (None if there was none)."""
    earlier = [x.rollouts for x in _evaluations(r, records) if x.rollouts < r.rollouts]
    return {
        "seed": r.seed,
        "success": r.success,
        "successes": r.successes,
        "rollouts": r.rollouts,
        "full": full,
        "stopped_early_at": min(earlier) if earlier else None,
        "rule": r.rule,
    }


def _seed_sd(cfg: StudyConfig, groups: Sequence[Group], steps: int | None, budget: float) -> dict[str, Any]:
    """The between-seed SD at one budget: pooled over its sizes with two or more fully evaluated seeds
    (:func:`~capfloor.search.statistics.measured_seed_sd`), beside the one the seed test assumes."""
    rates = [g.rates for g in groups]
    measured = measured_seed_sd(rates)
    assumed = seed_test(cfg, steps).seed_sd
    return {
        "budget": budget,
        "steps": steps,
        "measured": measured,
        "sizes": sum(1 for rs in rates if sum(s.full for s in rs) >= 2),
        "assumed": assumed,
        "measured_above_assumed": measured is not None and measured > assumed,
        "alpha": cfg.decision.alpha,
        "beta": cfg.decision.beta,
    }


def build_report(
    cfg: StudyConfig, records: list[TrialRecord], params_of: Callable[[float], int] | None = None
) -> FloorReport:
    """Assemble the report from a study's trial records. With ``params_of`` (the study backend's
    width -> parameters) the status is the planner's, which knows a search the trial budget stopped."""
    state = plan(records, cfg, params_of)[2] if params_of is not None else decide_floor(records, cfg)
    groups = state.all_groups or state.groups
    rows = [_group_row(g, state, cfg, records) for g in groups]
    # The fit is the scaling curve at the floor's budget: other budgets lie on other curves.
    at = [row for row in rows if same_budget(row["budget"], state.budget)]
    fit = fit_curve([(row["params"], row["seed_mean"], row["seeds"]) for row in at], cfg.target)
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
    # A training counts once, however many trials evaluated it: an ``extend`` trial replays the
    # batches its training ran before and adds the rest, so its rollouts include theirs.
    by_key: dict[str, int] = {}
    for r in records:
        if r.state == "complete" and r.rollouts:
            key = r.key if r.key is not None else f"#{r.number}"
            by_key[key] = max(by_key.get(key, 0), r.rollouts)
    levels = [(lv, _steps_at(records, lv.budget)) for lv in state.levels]
    return FloorReport(
        study=cfg.name,
        tasks=cfg.tasks,
        target=cfg.target,
        status=status,
        floor=floor_row,
        bracket=bracket,
        fit=asdict(fit) if fit is not None else None,
        candidates=rows,
        trainings=len(by_key),
        rollouts=sum(by_key.values()),
        floor_kind=state.kind,
        budget_check=_budget_check(state, cfg, lo_row, check_row),
        seed_spread=_seed_spread(cfg, floor_row, lo_row),
        budgets=[
            {
                "budget": lv.budget,
                "steps": steps,
                "floor_params": lv.floor.params if lv.floor is not None else None,
                "fail_params": lv.lo.params if lv.lo is not None else None,
                "seed_sd": _seed_sd(cfg, lv.groups, steps, lv.budget),
            }
            for lv, steps in levels
        ],
        multiknob=multiknob_state(records, cfg).summary() if decoupled_knobs(cfg.space) else None,
        rule=cfg.decision.rule,
        seed_sd=_seed_sd(cfg, state.groups, _steps_at(records, state.budget), state.budget),
        per_task=task_table(at, cfg.target),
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
    indifference zone (``target +- indifference``) means one seed can decide the floor.

    ``bracket_in_zone``: both seed means lie inside the zone. The test promises nothing there, so
    which of the two passes rests on noise: on a curve that flat, the floor is resolved no finer than
    the sizes the zone spans, whatever ``decision.resolution`` asks (docs/statistics.md).
    """
    d = cfg.decision.indifference
    out: dict[str, Any] = {"zone": 2 * d}
    for name, row in (("floor", floor_row), ("largest_fail", lo_row)):
        seeds = [s for s in (row or {}).get("seed_success", []) if s is not None]
        spread = max(seeds) - min(seeds) if len(seeds) > 1 else 0.0
        out[name] = {
            "seed_success": seeds,
            "seed_mean": (row or {}).get("seed_mean"),
            "spread": spread,
            "wider_than_zone": spread > 2 * d,
        }
    low, high = zone(cfg.target, d)  # the seed test's own (p0, p1)
    means = [out[name]["seed_mean"] for name in ("floor", "largest_fail")]
    out["bracket_in_zone"] = all(m is not None and low < m < high for m in means)
    out["zone_low"], out["zone_high"] = low, high
    return out


def floor_size(rep: FloorReport, checkpoint: Path | None) -> dict[str, Any] | None:
    """The floor in bytes: its parameters, its checkpoint's ``model.safetensors``, and the total files
    of its fp32 ONNX export and (with ``capfloor search --quantize int8``) its int8 export, where
    ``floor/latency.json`` measured them; None without a floor checkpoint. Sizes are read from the
    files as they are now (a latency.json from before the sizes were recorded gets them too)."""
    from capfloor.deploy.bench import export_bytes

    if rep.floor is None or checkpoint is None:
        return None
    lat = rep.latency or {}
    onnx = lat.get("onnx_export")
    int8 = lat.get("onnx_int8_export")
    size: dict[str, Any] = {
        "params": rep.floor["params"],
        "checkpoint": str(checkpoint),
        "checkpoint_bytes": export_bytes(Path(checkpoint) / "model.safetensors"),
        "onnx_export": onnx,
        "onnx_bytes": export_bytes(onnx) if onnx else None,
        "onnx_int8_export": int8,
        "onnx_int8_bytes": export_bytes(int8) if int8 else None,
    }
    if size["onnx_bytes"] and size["onnx_int8_bytes"]:
        size["int8_vs_fp32_onnx"] = round(size["onnx_int8_bytes"] / size["onnx_bytes"], 3)
    return size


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
    from capfloor.search.floor_int8 import floor_int8_eval_of
    from capfloor.search.floor_lerobot import floor_lerobot_of

    # shown only for the floor named now: a resumed search may have moved it since the measurement
    ckpt = floor_checkpoint(records, cfg, run_dir)
    rep.latency = floor_latency_of(run_dir, ckpt)
    rep.size = floor_size(rep, ckpt)
    rep.lerobot_export = floor_lerobot_of(run_dir, ckpt)
    if (rep.size or {}).get("onnx_int8_bytes") is not None:  # the search's --quantize int8 is on
        rep.int8 = floor_int8_eval_of(run_dir, ckpt)
    out = write_report(rep, run_dir)
    print_report(rep, console)
    if console is not None:
        console.print(f"report written to {out}")
    return rep
