"""The search commands: ``search``, ``worker``, ``report`` and ``sweep``."""

from __future__ import annotations

import json

import typer

from capfloor.cli._app import _console, app
from capfloor.common.errors import CapfloorError


@app.command("search")
def search_command(
    tasks: str = typer.Option(None, "--tasks", help="Task set; uses studies/<tasks>.yaml (tabletop)."),
    study: str = typer.Option(None, "--study", help="Study name in studies/ or a YAML file path."),
    target: float = typer.Option(
        None, "--target", help="Success rate the floor must reach, in (0, 1) (1 cannot be shown by rollouts)."
    ),
    seeds: int = typer.Option(
        None, "--seeds", help="Fewest training seeds the floor is decided on (the study's decision.seeds)."
    ),
    resolution: float = typer.Option(None, "--resolution", help="Stop at floor/largest fail <= this (1.25)."),
    trials: int = typer.Option(None, "--trials", help="Trainings of the whole study, budget check included."),
    workers: int = typer.Option(1, "--workers", help="Local worker processes (one per GPU if any)."),
    storage: str = typer.Option(None, "--storage", help="postgresql+psycopg2://... (default: journal)."),
    name: str = typer.Option(None, "--name", help="Study name (default: the study file's)."),
    teacher: str = typer.Option(None, "--teacher", help="Checkpoint to distil from, or auto."),
    run_dir: str = typer.Option(None, "--run-dir", help="Run directory (default runs/<name>)."),
    backend: str = typer.Option(
        "train_eval", "--backend", hidden=True, help="train_eval, oracle, or a JSON backend spec (tests)."
    ),
    bench: bool = typer.Option(
        True, "--bench/--no-bench", help="Export the floor to ONNX and measure its CPU latency at the end."
    ),
    quantize: str = typer.Option(
        None,
        "--quantize",
        help="int8: also quantize the floor's ONNX export (calibrated on the study's demos) and report "
        "its size and latency; kept when the search resumes (none: off). Default off.",
    ),
    overrides: list[str] = typer.Option(
        None, "--set", help="Override a study field, KEY=VALUE (repeatable): --set train.steps=300."
    ),
):
    """Find the smallest MINERVA policy meeting --target; rerun the same command to resume.

    The floor is the smallest size whose success averaged over training seeds meets --target.
    """
    from pathlib import Path

    from capfloor.configs.study import apply_overrides, check_target, resolve_study
    from capfloor.search.entry import QUANTIZE, run_search
    from capfloor.search.report import report_run

    if quantize is not None and quantize not in QUANTIZE:
        raise CapfloorError(f"--quantize {quantize} (choose one of {', '.join(QUANTIZE)})")
    if quantize == "int8" and not bench:
        raise CapfloorError("--quantize int8 quantizes the floor that --bench measures (drop --no-bench)")
    cfg = resolve_study(study, tasks)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    if target is not None:
        try:
            check_target(target)
        except ValueError as exc:
            raise CapfloorError(str(exc)) from exc
        if name is None and target != cfg.target:
            name = f"{cfg.name}-t{target:g}"
    cfg = cfg.with_overrides(
        name=name, target=target, teacher=teacher, seeds=seeds, resolution=resolution, max_trainings=trials
    )
    out = Path(run_dir) if run_dir else Path("runs") / cfg.name
    spec = json.loads(backend) if backend.startswith("{") else {"kind": backend}
    run_search(
        cfg,
        run_dir=out,
        storage=storage,
        workers=workers,
        backend_spec=spec,
        bench_floor=bench,
        quantize=quantize,
    )
    report_run(out, storage=storage, console=_console())


@app.command("worker")
def worker_command(
    storage: str = typer.Option(..., "--storage", help="The study's storage URL (postgresql+...)."),
    study: str = typer.Option(..., "--study", help="Study name (as created by capfloor search)."),
    run_dir: str = typer.Option(None, "--run-dir", help="Trial checkpoints dir (default runs/<study>)."),
):
    """Join a running search from another machine (needs the same storage and data)."""
    from pathlib import Path

    from capfloor.search.entry import run_worker
    from capfloor.sweep.runner import is_sweep_study, run_sweep_worker

    if is_sweep_study(storage, study):
        done = run_sweep_worker(storage, study, Path(run_dir) if run_dir else None)
        typer.echo(f"worker done: {done} sweep trainings run here, none left waiting")
        return
    state = run_worker(storage, study, Path(run_dir) if run_dir else None)
    floor = state.floor
    typer.echo(f"worker done: {state.reason}" + (f", floor {floor.params / 1e6:.3g}M" if floor else ""))


@app.command("report")
def report_command(
    run_dir: str = typer.Argument(..., help="Run directory of a search (runs/<study>)."),
    storage: str = typer.Option(None, "--storage", help="Storage URL when the study is not in the run dir."),
):
    """Print the floor table and write report/floor.md, floor.json and scaling.png (a sweep's run dir:
    report/sweep.md, sweep.json and sweep.png)."""
    from pathlib import Path

    from capfloor.search.report import report_run

    if (Path(run_dir) / "sweep.yaml").is_file():
        from capfloor.sweep.report import report_sweep

        report_sweep(Path(run_dir), storage=storage, console=_console())
        return
    report_run(Path(run_dir), storage=storage, console=_console())


@app.command("sweep")
def sweep_command(
    study: str = typer.Argument(..., help="Sweep file (studies/paper/*.yaml)."),
    storage: str = typer.Option(None, "--storage", help="postgresql+psycopg2://... (default: journal)."),
    run_dir: str = typer.Option(None, "--run-dir", help="Run directory (default runs/<name>)."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan and the time estimate only."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bars."),
    variants: list[str] = typer.Option(
        None, "--variants", help="Only these variants (repeatable or comma-separated), with the baseline."
    ),
    overrides: list[str] = typer.Option(
        None, "--set", help="Override a sweep field, KEY=VALUE (repeatable): seeds=[0], train.steps=6000."
    ),
):
    """A grid of variants x seeds (trainings shared by eval-only variants, and with other sweeps in
    the same runs/ folder); rerun to resume."""
    from pathlib import Path

    from capfloor.sweep.config import apply_sweep_overrides, format_plan, load_sweep, select_variants
    from capfloor.sweep.report import report_sweep
    from capfloor.sweep.runner import finished_jobs, run_sweep, trained_steps

    cfg = load_sweep(study)
    if overrides:
        cfg = apply_sweep_overrides(cfg, overrides)
    if variants:
        cfg = select_variants(cfg, [n.strip() for text in variants for n in text.split(",") if n.strip()])
    out = Path(run_dir) if run_dir else Path("runs") / cfg.name
    plan = run_sweep(cfg, out, storage=storage, dry_run=dry_run, progress=not quiet)
    if dry_run:
        typer.echo(format_plan(plan, finished_jobs(plan, out), trained_steps(plan, out)))
        return
    report_sweep(out, storage=storage, console=_console())
