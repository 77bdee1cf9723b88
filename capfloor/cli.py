"""The ``capfloor`` command line: one thin typer command per verb, each calling its pipeline stage.

Errors a user can fix (:class:`capfloor.errors.CapfloorError`, and the ``ValueError`` subclasses that
``minerva_models`` raises for bad configs and checkpoints) print as one line, ``error: ...``, and exit
with status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import os
import sys

import typer

from capfloor.errors import CapfloorError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Find the smallest MINERVA policy that still solves a fixed robot task set.",
)

_DEBUG = {"on": False}


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks instead of one-line errors.")):
    _DEBUG["on"] = debug or os.environ.get("CAPFLOOR_DEBUG") == "1"


def _user_error_types() -> tuple[type[BaseException], ...]:
    from minerva_models import MinervaError

    return (CapfloorError, MinervaError)


def main() -> None:
    """Console entry point with the one-line error contract."""
    try:
        app(standalone_mode=False)
    except KeyboardInterrupt:
        print("interrupted (the run directory is kept; rerun the same command to resume)", file=sys.stderr)
        sys.exit(130)
    except Exception as exc:  # noqa: BLE001 - the CLI boundary
        import click

        if isinstance(exc, click.exceptions.Exit):
            sys.exit(exc.exit_code)
        if isinstance(exc, click.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        if isinstance(exc, click.exceptions.Abort):
            sys.exit(130)
        if _DEBUG["on"] or not isinstance(exc, _user_error_types()):
            raise
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


# Commands are added below, one section per verb, each importing its stage lazily so that
# `capfloor --help` stays fast.


# --- demos / tasks (tabletop owner) ---


@app.command("demos")
def demos(
    taskset: str = typer.Argument("tabletop", help="Task set with a scripted expert (tabletop or a suite)."),
    out: str = typer.Option(..., "--out", help="Directory of the new LeRobot dataset."),
    suites: list[str] = typer.Option(None, "--suites", help="Only these suites (repeatable)."),
    episodes_per_task: int = typer.Option(None, "--episodes-per-task", help="Successful episodes per task."),
    resolution: int = typer.Option(None, "--resolution", help="Camera resolution in pixels (default 64)."),
    noise: float = typer.Option(None, "--noise", help="Std of the expert's action noise."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out."),
):
    """Record scripted-expert demos as a LeRobot v3 dataset (video storage)."""
    from capfloor.demos import DEFAULT_EPISODES_PER_TASK, DEFAULT_NOISE, record_demos
    from capfloor.tasksets import get_taskset

    ts = get_taskset(taskset)
    if suites:
        from capfloor.tasksets.tabletop import TabletopTaskSet

        if not isinstance(ts, TabletopTaskSet):
            raise CapfloorError(f"--suites applies to tabletop only (got task set {taskset!r})")
        ts = TabletopTaskSet(suites=suites, seed=ts.seed)
    summary = record_demos(
        ts,
        out,
        episodes_per_task=episodes_per_task or DEFAULT_EPISODES_PER_TASK,
        resolution=resolution,
        noise=DEFAULT_NOISE if noise is None else noise,
        overwrite=overwrite,
    )
    typer.echo(
        f"wrote {summary.episodes} episodes ({summary.frames} frames, {summary.attempts} attempts) "
        f"to {summary.root} in {summary.seconds:.0f} s"
    )


@app.command("tasks")
def tasks_command(
    names: list[str] = typer.Argument(None, help="Task sets to show with their tasks (default: all)."),
):
    """List the task sets, their tasks, and whether their simulator and data are available."""
    from rich.console import Console
    from rich.table import Table

    from capfloor.tasksets import taskset_names
    from capfloor.tasksets.catalog import catalog

    known = taskset_names()
    for name in names or []:
        if name not in known and ":" not in name:
            raise CapfloorError(f"unknown task set {name!r} (valid: {', '.join(known)}, or module:factory)")
    infos = catalog(names or None)
    console = Console()
    summary = Table("task set", "tasks", "simulator", "data", title="task sets")
    for info in infos:
        sim = "[red]error[/]" if info.error else ("[green]yes[/]" if info.simulator else "[yellow]no[/]")
        data = "-" if info.data is None else f"{info.data} ({'present' if info.data_present else 'absent'})"
        note = info.error or info.simulator_note
        summary.add_row(info.name, str(len(info.tasks)) if info.tasks else "?", f"{sim} {note}", data)
    console.print(summary)
    for info in infos if names else []:
        table = Table("id", "suite", "name", "max steps", "instruction", title=info.name)
        for task in info.tasks:
            table.add_row(str(task.task_id), task.suite, task.name, str(task.max_steps), task.instruction)
        console.print(table)


# --- search / worker / report (search owner) ---


@app.command("search")
def search_command(
    tasks: str = typer.Option(None, "--tasks", help="Task set; uses studies/<tasks>.yaml (tabletop)."),
    study: str = typer.Option(None, "--study", help="Study name in studies/ or a YAML file path."),
    target: float = typer.Option(None, "--target", help="Success rate the floor must reach, in (0, 1]."),
    seeds: int = typer.Option(None, "--seeds", help="Training seeds that confirm the finalist (default 3)."),
    resolution: float = typer.Option(None, "--resolution", help="Stop at floor/largest fail <= this (1.25)."),
    trials: int = typer.Option(None, "--trials", help="Training budget, confirmation seeds included."),
    workers: int = typer.Option(1, "--workers", help="Local worker processes (one per GPU if any)."),
    storage: str = typer.Option(None, "--storage", help="postgresql+psycopg2://... (default: journal)."),
    name: str = typer.Option(None, "--name", help="Study name (default: the study file's)."),
    teacher: str = typer.Option(None, "--teacher", help="Checkpoint every candidate is distilled from."),
    run_dir: str = typer.Option(None, "--run-dir", help="Run directory (default runs/<name>)."),
    backend: str = typer.Option("train_eval", "--backend", hidden=True, help="train_eval or oracle."),
):
    """Find the smallest MINERVA policy meeting --target; rerun the same command to resume."""
    from pathlib import Path

    from rich.console import Console

    from capfloor.report import report_run
    from capfloor.search import run_search
    from capfloor.study import check_target, resolve_study

    cfg = resolve_study(study, tasks)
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
    run_search(cfg, run_dir=out, storage=storage, workers=workers, backend_spec={"kind": backend})
    report_run(out, storage=storage, console=Console())


@app.command("worker")
def worker_command(
    storage: str = typer.Option(..., "--storage", help="The study's storage URL (postgresql+...)."),
    study: str = typer.Option(..., "--study", help="Study name (as created by capfloor search)."),
    run_dir: str = typer.Option(None, "--run-dir", help="Trial checkpoints dir (default runs/<study>)."),
):
    """Join a running search from another machine (needs the same storage and data)."""
    from pathlib import Path

    from capfloor.search import run_worker

    state = run_worker(storage, study, Path(run_dir) if run_dir else None)
    floor = state.floor
    typer.echo(f"worker done: {state.reason}" + (f", floor {floor.params / 1e6:.3g}M" if floor else ""))


@app.command("report")
def report_command(
    run_dir: str = typer.Argument(..., help="Run directory of a search (runs/<study>)."),
    storage: str = typer.Option(None, "--storage", help="Storage URL when the study is not in the run dir."),
):
    """Print the floor table and write report/floor.md, floor.json and scaling.png."""
    from pathlib import Path

    from rich.console import Console

    from capfloor.report import report_run

    report_run(Path(run_dir), storage=storage, console=Console())
