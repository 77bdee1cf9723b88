"""The report's words: ``floor.md`` and the terminal's table, from a
:class:`~capfloor.search.report.FloorReport`.

The floor line says the floor in seed terms (the smallest size whose success averaged over training
seeds meets the target) with its seed mean, seed-aware interval and how many seeds pass on their own;
the table gives each size's training seeds (``seed 0: 10.0% (20, stopped early -> 100)``: stopped
early by the rollout test at 20 rollouts, then evaluated to 100 by an ``extend`` trial), the
between-seed SD measured beside the assumed one, and whether the seed test has decided it. A narrow
terminal gets the table without the split, the suites and the rollouts (``floor.md`` keeps them).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from capfloor.search.report_plot import fmt_params, suite_columns
from capfloor.search.report_tasks import task_table_markdown

__all__ = ["print_report", "to_markdown"]


_m = fmt_params


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


_DEFINITION = {
    "seeds": "the smallest size whose success averaged over training seeds meets the target",
    "pooled": "the smallest size whose rollouts pooled over seeds meet the target (decision.rule: pooled)",
}


def _floor_line(rep: Any) -> str:
    if rep.floor is None:
        return f"no candidate meets the target {rep.target:.0%} ({rep.status})"
    f = rep.floor
    name = "floor" if f["status"].startswith("FLOOR") else "best floor so far"
    at = f" at {f['steps']:,} steps" if f.get("steps") is not None else ""
    line = (
        f"{name} ({_DEFINITION.get(rep.rule, _DEFINITION['seeds'])} {rep.target:.0%}): "
        f"{_m(f['params'])} params{at}, {_seed_mean(f)} over {_n(f['seeds'], 'seed')} "
        f"({f['rollouts']} rollouts), {_passing(f)} seeds at or above the target"
    )
    if rep.rule == "pooled":
        lo, hi = f["pooled_interval"]
        line += f"; pooled {_pct(f['pooled_success'])}% [{_pct(lo)}, {_pct(hi)}]"
    if rep.bracket is not None:
        line += (
            f"; largest failing below: {_m(rep.bracket['fail_params'])} (ratio {rep.bracket['ratio']:.2f})"
        )
    if rep.fit is not None and rep.fit.get("crossing_params"):
        line += f"; fitted curve crosses {rep.target:.0%} at {_m(rep.fit['crossing_params'])}"
    return line


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}" + ("" if count == 1 else "s")


def _seed_mean(row: dict) -> str:
    lo, hi = row["seed_interval"]
    return f"seed mean {_pct(row['seed_mean'])}% [{_pct(lo)}, {_pct(hi)}]"


def _passing(row: dict) -> str:
    return f"{round(row['pass_fraction'] * row['seeds'])}/{row['seeds']}"


def _seed_text(s: dict) -> str:
    """``seed 0: 10.0% (20, stopped early -> 100)``: its success, and the rollouts behind it."""
    if s["stopped_early_at"] is not None:
        n = f"{s['stopped_early_at']}, stopped early -> {s['rollouts']}"
    else:
        n = f"{s['rollouts']}" + ("" if s["full"] else ", stopped early")
    return f"seed {s['seed']}: {_pct(s['success'])}% ({n})"


def _seed_short(s: dict) -> str:
    """The terminal's ``0: 10.0 (20->100)``: seed 0 stopped early at 20 rollouts, then evaluated to 100."""
    if s["stopped_early_at"] is not None:
        n = f"{s['stopped_early_at']}->{s['rollouts']}"
    else:
        n = f"{s['rollouts']}" + ("" if s["full"] else ", stopped")
    return f"{s['seed']}: {_pct(s['success'])} ({n})"


def _sd_cell(row: dict) -> str:
    return f"{_pct(row['seed_sd_measured'])} ({_pct(row['seed_sd_assumed'])})"


def _result(row: dict | None) -> str:
    if row is None:
        return "-"
    seeds = ", ".join(_pct(s) for s in row["seed_success"])
    return f"{_seed_mean(row)} at {row['steps'] or 0:,} steps ({_n(row['seeds'], 'seed')}: {seeds})"


def _kind_line(rep: Any) -> str:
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
    return f"{what}: unchecked (budget check {bc.get('not_run') or 'not run'})"


def _seed_sd_line(sd: dict | None) -> str | None:
    """The between-seed SD measured at the floor's budget beside the assumed one (in points)."""
    if not sd:
        return None
    at = f" at {sd['steps']:,} steps" if sd.get("steps") is not None else ""
    assumed = f"{_pct(sd['assumed'])} points"
    if sd["measured"] is None:
        return (
            f"between-seed SD{at}: not measured yet (no size has two fully evaluated seeds); "
            f"the seed test assumes {assumed}"
        )
    line = (
        f"between-seed SD{at}: {_pct(sd['measured'])} points measured (pooled over {_n(sd['sizes'], 'size')} "
        f"with two or more fully evaluated seeds), {assumed} assumed by the seed test"
    )
    if sd["measured_above_assumed"]:
        line += (
            f"; MEASURED ABOVE ASSUMED: the error rates the study promises (alpha {sd['alpha']:.0%}, "
            f"beta {sd['beta']:.0%}) hold at the assumed SD; the test used it updated with the "
            f"seeds' spread (decision.seed_sd: {sd['measured']:.2f} assumes the measured SD from the start)"
        )
    return line


def _seed_lines(rep: Any) -> list[str]:
    sp = rep.seed_spread or {}
    lines = []
    sd_line = _seed_sd_line(rep.seed_sd)
    if sd_line is not None:
        lines.append(sd_line)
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
    if sp.get("bracket_in_zone"):
        lines.append(
            f"the floor ({_pct(sp['floor']['seed_mean'])}%) and the largest failure below it "
            f"({_pct(sp['largest_fail']['seed_mean'])}%) both lie INSIDE the indifference zone "
            f"({_pct(sp['zone_low'])}-{_pct(sp['zone_high'])}%): which one passes rests on noise, so the "
            "floor is resolved no finer than the sizes the zone spans (a coarser decision.resolution, "
            "or more seeds and a narrower zone, resolves it)"
        )
    return lines


def _columns(
    suites: list[str], headers: list[str], seed_text: Callable[[dict], str], sep: str, terse: bool = False
) -> list[tuple[str, Callable[[dict], str]]]:
    """The candidate table's ``(header, cell)`` columns; ``sep`` joins a size's training seeds'
    ``seed_text``. ``terse`` (a narrow terminal) keeps what the decision reads: no split, suites or
    rollouts (floor.md has them)."""
    cols: list[tuple[str, Callable[[dict], str]]] = [("params", lambda c: _m(c["params"]))]
    if not terse:
        cols.append(("vision / head", lambda c: f"{_m(c['vision_params'])} / {_m(c['head_params'])}"))
    cols += [
        ("steps", lambda c: "-" if c["steps"] is None else str(c["steps"])),
        (
            "seed mean % [95% CI]",
            lambda c: (
                f"{_pct(c['seed_mean'])} [{_pct(c['seed_interval'][0])}, {_pct(c['seed_interval'][1])}]"
            ),
        ),
    ]
    if not terse:
        cols += [
            (h, lambda c, s=s: _pct(c["per_suite"].get(s))) for s, h in zip(suites, headers, strict=True)
        ]
    cols += [
        ("training seeds: success % (rollouts)", lambda c: sep.join(seed_text(s) for s in c["seed_rates"])),
        ("seed SD (assumed)", _sd_cell),
        ("seeds passing", _passing),
    ]
    if not terse:
        cols.append(("rollouts", lambda c: str(c["rollouts"])))
    cols += [("decided", lambda c: "yes" if c["decided"] else "no"), ("status", lambda c: c["status"])]
    return cols


def to_markdown(rep: Any) -> str:
    columns = _columns(*suite_columns(rep.candidates), _seed_text, "; ")
    lines = [
        f"# Capacity floor: {rep.study} ({rep.tasks}, target {rep.target:.0%})",
        "",
        f"**{_floor_line(rep)}**",
        "",
        f"**{_kind_line(rep)}**",
        "",
        *[f"- {line}" for line in _seed_lines(rep)],
        *[f"- {line}" for line in (rep.multiknob or {}).get("lines", [])],
        *[f"- {line}" for line in _size_lines(rep)],
        *[f"- {line}" for line in _latency_lines(rep)],
        *[f"- {line}" for line in _int8_lines(rep)],
        "",
        f"Status: {rep.status}. {rep.trainings} trainings, {rep.rollouts} rollouts. Each size is decided "
        f"on its training seeds (decision.rule: {rep.rule}); its 95% interval counts the spread between "
        "seeds as well as the rollouts'.",
        "",
        "| " + " | ".join(h for h, _ in columns) + " |",
        "|---" * len(columns) + "|",
    ]
    for c in rep.candidates:
        lines.append("| " + " | ".join(cell(c) for _, cell in columns) + " |")
    lines += ["", *task_table_markdown(rep.per_task, rep.target)]
    lines += ["", "![scaling](scaling.png)", ""]
    return "\n".join(lines)


# The terminal's shorter headers.
_SHORT = {
    "vision / head": "vision/head",
    "seed mean % [95% CI]": "seed mean [95% CI]",
    "training seeds: success % (rollouts)": "seeds: % (rollouts)",
    "seed SD (assumed)": "SD (assumed)",
    "seeds passing": "pass",
}


def _table(rep: Any, terse: bool) -> Any:
    """The candidate table for the terminal: a size's seeds one a line, ``20->100`` for a seed stopped
    early at 20 rollouts and evaluated to 100 by its ``extend`` trial."""
    from rich.table import Table

    table = Table(
        title=f"{rep.study}: target {rep.target:.0%} on {rep.tasks} (success in %)",
        caption="seeds: each training seed's success (its rollouts; A->B: stopped early at A, then "
        "evaluated on the rest of the init states, B in all); SD: between seeds, measured (assumed by the "
        "seed test)",
    )
    columns = _columns(*suite_columns(rep.candidates), _seed_short, "\n", terse=terse)
    for header, _ in columns:
        seeds = header.startswith("training seeds")
        table.add_column(
            _SHORT.get(header, header),
            justify="left" if seeds or header == "status" else "right",
            no_wrap=seeds,
        )
    for c in rep.candidates:
        style = (
            "bold green"
            if c["status"] in ("FLOOR", "best so far")
            else ("red" if "fail" in c["status"] else None)
        )
        table.add_row(*(cell(c) for _, cell in columns), style=style)
    return table


def print_report(rep: Any, console: Any = None) -> None:
    """The candidate table and the floor line, on the terminal."""
    from rich.console import Console
    from rich.measure import Measurement

    console = console or Console()
    if not console.is_terminal:  # a log file or pipe: no reason to wrap at 80 columns
        console.width = max(console.width, 160)
    table = _table(rep, terse=False)
    if Measurement.get(console, console.options.update_width(10_000), table).maximum > console.width:
        table = _table(rep, terse=True)  # a narrow terminal: the split, suites and rollouts are in floor.md
    console.print(table)
    console.print(_floor_line(rep))
    console.print(_kind_line(rep), style="bold")
    for line in _seed_lines(rep):
        console.print(line, style="yellow" if ("WIDER" in line or "ABOVE" in line) else None)
    for line in (rep.multiknob or {}).get("lines", []):
        console.print(line, style="bold")
    for line in _size_lines(rep) + _latency_lines(rep) + _int8_lines(rep):
        console.print(line)


def _bytes(n: int | None) -> str:
    if n is None:
        return "-"
    for unit, scale in (("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.2f} {unit} ({n:,} bytes)"
    return f"{n} bytes"


def _size_lines(rep: Any) -> list[str]:
    """The floor in bytes: parameters, fp32 checkpoint and ONNX export, and the int8 export if any."""
    size = getattr(rep, "size", None)
    if not size:
        return []
    line = (
        f"floor size: {_m(size['params'])} params; fp32: model.safetensors {_bytes(size['checkpoint_bytes'])}"
    )
    if size.get("onnx_bytes") is not None:
        line += f", ONNX export {_bytes(size['onnx_bytes'])}"
    if size.get("onnx_int8_bytes") is not None:
        line += f"; int8 ONNX export {_bytes(size['onnx_int8_bytes'])}"
        if size.get("int8_vs_fp32_onnx") is not None:
            line += f" ({size['int8_vs_fp32_onnx']:.2f}x the fp32 export)"
        line += f": {size['onnx_int8_export']}"
    lines = [line]
    if getattr(rep, "lerobot_export", None):
        lines.append(f"lerobot pretrained_model: {rep.lerobot_export} (lerobot-eval --policy.path=<it>)")
    return lines


def _latency_lines(rep: Any) -> list[str]:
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
    lines = [
        f"latency per control step at {threads} threads: {cells} (load {lat['load_avg_before']:.1f}); "
        f"ONNX export: {lat['onnx_export']}"
    ]
    if lat.get("int8_vs_fp32"):
        ratio = " / ".join(f"{lat['int8_vs_fp32'][n]:.2f}x" for n in sorted(lat["int8_vs_fp32"]))
        calib = lat.get("int8_calibration") or {}
        lines.append(
            f"int8 (ONNX Runtime, QDQ) step at {threads} threads: {ratio} the fp32 ONNX step; calibrated on "
            f"{calib.get('windows', '?')} windows of {calib.get('source', '?')}"
        )
    return lines


def _rate_text(r: dict) -> str:
    lo, hi = r["ci95"]
    return f"{_pct(r['success'])}% [{_pct(lo)}-{_pct(hi)}] over {r['rollouts']:,} rollouts"


def _int8_lines(rep: Any) -> list[str]:
    """The floor's int8 closed-loop success beside its fp32 one (``capfloor search --quantize int8``)."""
    cl = getattr(rep, "int8", None)
    if not cl:
        return []
    int8, fp32 = cl["int8"], cl["fp32"]
    line = f"int8 closed loop (ONNX Runtime int8): {_rate_text(int8)} (init states 0-{int8['inits'] - 1})"
    if fp32 is None:
        return [line + "; the search decided on it (eval.runtime: onnx-int8)"]
    inits = "the same init states" if cl["same_inits"] else f"init states 0-{fp32['inits'] - 1}"
    return [f"{line}; fp32 ({fp32['runtime']}, the search's evaluation): {_rate_text(fp32)} of {inits}"]
