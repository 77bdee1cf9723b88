"""The ``capfloor`` command line: one thin typer command per verb, each calling its pipeline stage.

Errors a user can fix (:class:`capfloor.common.errors.CapfloorError`, and the ``ValueError`` subclasses that
``minerva_models`` raises for bad configs and checkpoints) print as one line, ``error: ...``, and exit
with status 2; ``--debug`` shows the traceback instead. A SIGTERM (``kill``, ``timeout``, a cluster
scheduler's preemption) stops a command as Ctrl-C does, so its clean-up runs (worker pools, temporary
ONNX exports, an interrupted trial marked for resumption); the status is then 143 instead of 130.
"""

from __future__ import annotations

import json
import os
import signal
import sys

import typer

from capfloor.common.errors import CapfloorError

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


_INTERRUPTED = 130  # the shell's status for SIGINT
_TERMINATED = 143  # ... and for SIGTERM
_SIGTERM = {"received": False}


def _on_sigterm(signum, frame) -> None:
    """SIGTERM as Ctrl-C: a KeyboardInterrupt in the main thread unwinds through every ``finally`` and
    context manager (Python's default for SIGTERM is to die on the spot, leaving them undone)."""
    _SIGTERM["received"] = True
    raise KeyboardInterrupt


def main() -> None:
    """Console entry point with the one-line error contract."""
    _SIGTERM["received"] = False
    signal.signal(signal.SIGTERM, _on_sigterm)
    code = _run_app()
    if code == _INTERRUPTED:
        print("interrupted (the run directory is kept; rerun the same command to resume)", file=sys.stderr)
        sys.exit(_TERMINATED if _SIGTERM["received"] else _INTERRUPTED)
    if isinstance(code, int) and code:
        sys.exit(code)


def _click_exceptions() -> tuple[tuple[type[BaseException], ...], tuple[type[BaseException], ...]]:
    """(aborts, exits) as typer raises them: typer >= 0.2x ships its own copy of click, whose
    exception classes are not click's (``typer.Abort``/``typer.Exit`` are public, its usage errors
    are not); older typer raises click's own."""
    aborts: list[type[BaseException]] = [typer.Abort]
    exits: list[type[BaseException]] = [typer.Exit]
    try:
        import click
    except ImportError:  # typer with its own click needs no click installed
        pass
    else:
        aborts.append(click.exceptions.Abort)
        exits.append(click.exceptions.Exit)
    return tuple(aborts), tuple(exits)


def _is_usage_error(exc: BaseException) -> bool:
    """A command-line usage error (unknown option, missing argument, bad value) from either click:
    both copies' ``ClickException`` know how to print themselves (``show``) and their exit status."""
    return callable(getattr(exc, "show", None)) and isinstance(getattr(exc, "exit_code", None), int)


def _run_app() -> int | None:
    """Run the app; returns an exit code. A Ctrl-C comes back as 130 whichever way typer reports it:
    typer 0.2x raises ``Exit(130)``, which non-standalone mode *returns*; click raises ``Abort``."""
    aborts, exits = _click_exceptions()
    try:
        return app(standalone_mode=False)
    except (KeyboardInterrupt, *aborts):
        return _INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - the CLI boundary
        if isinstance(exc, exits):
            return exc.exit_code
        if _is_usage_error(exc):
            exc.show()
            return exc.exit_code
        if _DEBUG["on"] or not isinstance(exc, _user_error_types()):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2


# Commands are added below, one section per verb, each importing its stage lazily so that
# `capfloor --help` stays fast.


# --- demos / tasks (tabletop owner) ---


@app.command("demos")
def demos(
    taskset: str = typer.Argument(
        "tabletop", help="Task set with a scripted expert (tabletop, libero, libero_object, ...)."
    ),
    out: str = typer.Option(..., "--out", help="Directory of the new LeRobot dataset."),
    suites: list[str] = typer.Option(None, "--suites", help="Only these suites (repeatable)."),
    episodes_per_task: int = typer.Option(None, "--episodes-per-task", help="Successful episodes per task."),
    resolution: int = typer.Option(None, "--resolution", help="Camera pixels (64 tabletop, 256 LIBERO)."),
    noise: float = typer.Option(None, "--noise", help="Std of the expert's action noise."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out."),
    workers: int = typer.Option(
        1, "--workers", help="LIBERO: suites recorded in parallel processes (rerun to resume a cut-off run)."
    ),
):
    """Record scripted-expert demos as a LeRobot v3 dataset (video storage)."""
    from capfloor.demos.record import DEFAULT_EPISODES_PER_TASK, DEFAULT_NOISE, record_demos
    from capfloor.tasksets.registry import get_taskset

    ts = get_taskset(taskset)
    if suites:
        from capfloor.tasksets.tabletop.taskset import TabletopTaskSet

        if not isinstance(ts, TabletopTaskSet):
            raise CapfloorError(f"--suites applies to tabletop only (got task set {taskset!r})")
        ts = TabletopTaskSet(suites=suites, seed=ts.seed)
    if getattr(ts, "make_demo_source", None) is not None:
        # hours of rendering: per-task parts that a rerun resumes (capfloor.demos.parts)
        from capfloor.demos.parts import record_demos_in_parts

        summary = record_demos_in_parts(
            ts,
            out,
            episodes_per_task=DEFAULT_EPISODES_PER_TASK if episodes_per_task is None else episodes_per_task,
            resolution=resolution,
            noise=DEFAULT_NOISE if noise is None else noise,
            workers=workers,
            overwrite=overwrite,
        )
    else:
        summary = record_demos(
            ts,
            out,
            episodes_per_task=DEFAULT_EPISODES_PER_TASK if episodes_per_task is None else episodes_per_task,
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
    from rich.table import Table

    from capfloor.catalog import catalog
    from capfloor.tasksets.registry import taskset_names

    known = taskset_names()
    for name in names or []:
        if name not in known and ":" not in name:
            raise CapfloorError(f"unknown task set {name!r} (valid: {', '.join(known)}, or module:factory)")
    infos = catalog(names or None)
    console = _console()
    summary = Table("task set", "tasks", "simulator", "data", title="task sets")
    for info in infos:
        sim = "[red]error[/]" if info.error else ("[green]yes[/]" if info.simulator else "[yellow]no[/]")
        data = "-" if info.data is None else f"{info.data} ({info.data_note})"
        note = info.error or info.simulator_note
        summary.add_row(info.name, str(len(info.tasks)) if info.tasks else "?", f"{sim} {note}", data)
    console.print(summary)
    for info in infos if names else []:
        table = Table("id", "suite", "name", "max steps", "instruction", title=info.name)
        for task in info.tasks:
            table.add_row(str(task.task_id), task.suite, task.name, str(task.max_steps), task.instruction)
        console.print(table)


# --- train / eval / distill (train/eval owner) ---


def _console():
    """A rich console; off a terminal (a log file, a pipe) wide enough that report tables keep their
    columns instead of wrapping every cell at rich's default 80."""
    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=240)


def _parse_view_map(text: str | None) -> dict[str, str] | None:
    if not text:
        return None
    pairs = [p.split("=", 1) for p in text.split(",") if p.strip()]
    if any(len(p) != 2 for p in pairs):
        raise CapfloorError(
            f"--view-map {text!r} must read 'dataset_view=our_view,...' (e.g. 'image2=wrist_image')"
        )
    return {k.strip(): v.strip() for k, v in pairs}


def _run_training(cfg, out: str, quiet: bool) -> None:
    from pathlib import Path

    from capfloor.train.loop import train

    checkpoint = train(cfg, Path(out), progress=not quiet)
    typer.echo(f"checkpoint: {checkpoint}")


@app.command("train")
def train_command(
    tasks: str = typer.Option("tabletop", "--tasks", help="Task set name (or module:factory)."),
    model: str = typer.Option("minerva-0.5m", "--model", help="Preset name or a YAML MinervaConfig file."),
    head: str = typer.Option(None, "--head", help="l1 or flow (default: the preset's)."),
    steps: int = typer.Option(2000, "--steps", help="Optimiser steps."),
    batch_size: int = typer.Option(128, "--batch-size", help="Windows per step."),
    lr: float = typer.Option(1e-4, "--lr", help="Peak AdamW learning rate."),
    teacher: str = typer.Option(None, "--teacher", help="Checkpoint to distil from (frozen)."),
    distill_weight: float = typer.Option(1.0, "--distill-weight", help="Weight of the distillation term."),
    seed: int = typer.Option(0, "--seed", help="Seed of initialisation, sampling and noise."),
    dataset: str = typer.Option(
        None,
        "--dataset",
        help="LeRobot v3 dataset root or cached repo id (default: the task set's, see `capfloor tasks`; "
        "tabletop's data/tabletop is recorded on first use).",
    ),
    view_map: str = typer.Option(None, "--view-map", help="Dataset views to ours: 'image2=wrist_image,...'."),
    device: str = typer.Option("auto", "--device", help="auto, cpu, cuda or cuda:N."),
    checkpoint_every: int = typer.Option(1000, "--checkpoint-every", help="Steps between checkpoints."),
    out: str = typer.Option(..., "--out", help="Run directory (rerun the same command to resume)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    compile_model: bool = typer.Option(
        False, "--compile/--no-compile", help="torch.compile the loss and backward (compiles first)."
    ),
    history_grad: bool = typer.Option(
        True,
        "--history-grad/--no-history-grad",
        help="Gradients through the older observation frames' encoding (off: 1.3-1.7x faster at 64 px, "
        "but lower success).",
    ),
):
    """Train a MINERVA policy on a task set's demos; resumes if --out holds an unfinished run."""
    from capfloor.configs.train import TrainConfig, build_model_config
    from capfloor.tasksets.registry import get_taskset

    ts = get_taskset(tasks)
    cfg = TrainConfig(
        tasks=tasks,
        dataset=dataset,
        model=build_model_config(model, ts, head=head),
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        teacher=teacher,
        distill_weight=distill_weight,
        checkpoint_every=checkpoint_every,
        device=device,
        view_map=_parse_view_map(view_map),
        compile=compile_model,
        history_grad=history_grad,
    )
    _run_training(cfg, out, quiet)


@app.command("distill")
def distill_command(
    teacher: str = typer.Argument(..., help="Teacher checkpoint dir."),
    student: str = typer.Argument(
        ..., help="Preset name, YAML MinervaConfig, or a width scale of the teacher."
    ),
    tasks: str = typer.Option("tabletop", "--tasks", help="Task set name (or module:factory)."),
    head: str = typer.Option(
        None,
        "--head",
        help="Student head: l1 or flow (default: the teacher's; a YAML STUDENT keeps its own). A flow "
        "student needs a flow teacher; an l1 student learns any teacher's chunks.",
    ),
    steps: int = typer.Option(2000, "--steps", help="Optimiser steps."),
    batch_size: int = typer.Option(128, "--batch-size", help="Windows per step."),
    lr: float = typer.Option(1e-4, "--lr", help="Peak AdamW learning rate."),
    distill_weight: float = typer.Option(1.0, "--distill-weight", help="Weight of the distillation term."),
    seed: int = typer.Option(0, "--seed", help="Seed of initialisation, sampling and noise."),
    dataset: str = typer.Option(
        None,
        "--dataset",
        help="LeRobot v3 dataset root or cached repo id (default: the task set's, see `capfloor tasks`; "
        "tabletop's data/tabletop is recorded on first use).",
    ),
    view_map: str = typer.Option(None, "--view-map", help="Dataset views to ours: 'image2=wrist_image,...'."),
    device: str = typer.Option("auto", "--device", help="auto, cpu, cuda or cuda:N."),
    out: str = typer.Option(..., "--out", help="Run directory (rerun the same command to resume)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
):
    """Train a smaller student from a frozen teacher (flow: velocity distillation; l1: teacher chunks)."""
    from pathlib import Path

    from capfloor.configs.train import TrainConfig, build_model_config
    from capfloor.tasksets.registry import get_taskset
    from minerva_models import load_checkpoint

    if not (Path(teacher) / "config.json").is_file():
        raise CapfloorError(
            f"teacher checkpoint {teacher!r} not found (pass a checkpoint dir from `capfloor train`)"
        )
    ts = get_taskset(tasks)
    teacher_policy, _ = load_checkpoint(teacher)
    # The teacher's head, not the preset's: a flow student needs a flow teacher, and the search
    # trains l1 teachers, so a flow preset could not distil from the checkpoints it writes.
    if head is None and not student.endswith((".yaml", ".yml", ".json")):
        head = teacher_policy.config.head
    model = build_model_config(student, ts, head=head, base=teacher_policy.config)
    cfg = TrainConfig(
        tasks=tasks,
        dataset=dataset,
        model=model,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        teacher=teacher,
        distill_weight=distill_weight,
        device=device,
        view_map=_parse_view_map(view_map),
    )
    _run_training(cfg, out, quiet)


@app.command("eval")
def eval_command(
    checkpoint: str = typer.Argument(
        ..., help="Checkpoint dir, or 'expert' for the task set's scripted expert."
    ),
    tasks: str = typer.Option("tabletop", "--tasks", help="Task set name (or module:factory)."),
    episodes: int = typer.Option(50, "--episodes", help="Rollouts per task (init states 0..N-1)."),
    workers: int = typer.Option(1, "--workers", help="Parallel simulator processes."),
    strategy: str = typer.Option("temporal_ensembling", "--strategy", help="Execution strategy."),
    horizon: int = typer.Option(
        None, "--horizon", help="Actions per chunk before replanning (chunking/bid/rtc)."
    ),
    temperature: float = typer.Option(None, "--temperature", help="Flow sampling's initial-noise scale."),
    ensemble_decay: float = typer.Option(
        None, "--ensemble-decay", help="Temporal ensembling weights exp(-C*i), i=0 oldest (0.01; <0: newest)."
    ),
    candidates: int = typer.Option(None, "--candidates", help="Chunks BID samples per replan (16)."),
    permute_tasks: str = typer.Option(
        None, "--permute-tasks", help="Probe: rotate, first, or a seed (task-id mapping rewritten)."
    ),
    runtime: str = typer.Option(
        "torch", "--runtime", help="torch, onnx (exported, ONNX Runtime) or onnx-int8."
    ),
    video: str = typer.Option(None, "--video", help="Write an mp4 of every rollout into this directory."),
    out: str = typer.Option(None, "--out", help="JSON result path (default: beside the checkpoint)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
):
    """Closed-loop success per task and suite, with Wilson 95% intervals."""
    from pathlib import Path

    from rich.table import Table

    from capfloor.configs.eval import EvalOptions
    from capfloor.deploy.lerobot import capfloor_checkpoint
    from capfloor.evaluate.evaluator import evaluate
    from capfloor.evaluate.worker import EXPERT

    options = EvalOptions(strategy, horizon, temperature, ensemble_decay, candidates, permute_tasks)
    # a lerobot pretrained_model dir is converted first, its task ids matched to the task set's
    with capfloor_checkpoint(checkpoint, tasks) as ckpt:
        result = evaluate(
            ckpt,
            tasks,
            episodes,
            workers,
            video_dir=video,
            progress=not quiet,
            options=options,
            runtime=runtime,
        )
    name = f"eval_{tasks.replace(':', '_')}.json"
    default = Path(f"expert_{name}") if checkpoint == EXPERT else Path(checkpoint).parent / name
    path = result.save(Path(out) if out else default)
    table = Table(title=f"{checkpoint} on {tasks} ({result.n_rollouts} rollouts, {result.wall_s:.0f} s)")
    for col in ("suite", "success", "95% CI", "rollouts", "mean length"):
        table.add_column(col)
    for suite, s in result.per_suite().items():
        lo, hi = s["ci95"]
        table.add_row(
            suite, f"{s['success']:.1%}", f"{lo:.1%}-{hi:.1%}", str(s["n"]), f"{s['mean_length']:.0f}"
        )
    lo, hi = result.interval
    table.add_row(
        "overall (suite mean)", f"{result.overall:.1%}", f"{lo:.1%}-{hi:.1%}", str(result.n_rollouts), ""
    )
    _console().print(table)
    if result.left_out:
        typer.echo(
            f"left out {len(result.left_out)} task(s): "
            + "; ".join(f"{k} ({v})" for k, v in result.left_out.items())
        )
    typer.echo(f"wrote {path}")


# --- search / worker / report (search owner) ---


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


@app.command("bench")
def bench_command(
    policy: str = typer.Argument(..., help="A preset name (minerva-0.5m, ...) or a checkpoint directory."),
    head: str = typer.Option(None, "--head", help="l1 or flow (presets only; default: the preset's)."),
    threads: int = typer.Option(2, "--threads", help="torch CPU threads."),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    steps: int = typer.Option(100, "--steps", help="Timed steps per measurement."),
    image_size: int = typer.Option(None, "--image-size", help="Preset image size (default: LIBERO's 144)."),
    crop_size: int = typer.Option(None, "--crop-size", help="Preset crop size (default: LIBERO's 128)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object."),
    tune: bool = typer.Option(
        True, "--tune/--no-tune", help="OpenMP wait policy by machine load + malloc thresholds."
    ),
    compile_model: bool = typer.Option(
        False, "--compile/--no-compile", help="torch.compile the encoder and head (compiled in warm-up)."
    ),
    runtime: str = typer.Option(
        "torch", "--runtime", help="torch, onnx (exported, ONNX Runtime) or onnx-int8."
    ),
):
    """Parameter counts, latency per control step and per chunk, and memory of one policy."""
    import json

    from capfloor.deploy.bench import bench, format_result

    if head is not None and head not in ("l1", "flow"):
        raise CapfloorError(f"--head must be l1 or flow, got {head!r}")
    result = bench(
        policy,
        head,
        threads,
        device,
        steps,
        image_size=image_size,
        crop_size=crop_size,
        tune=tune,
        compile_model=compile_model,
        runtime=runtime,
    )
    typer.echo(json.dumps(result) if as_json else format_result(result))


# --- export / import (deployment) ---


@app.command("export")
def export_command(
    checkpoint: str = typer.Argument(..., help="Checkpoint dir written by `capfloor train`."),
    fmt: str = typer.Option(
        "onnx",
        "--format",
        help="onnx (two graphs + a manifest, for ONNX Runtime) or lerobot (a pretrained_model dir).",
    ),
    out: str = typer.Option(..., "--out", help="Directory to write (replaced if it exists)."),
    quantize: str = typer.Option(None, "--quantize", help="int8: ONNX static quantization (QDQ)."),
    calib_demos: str = typer.Option(
        None, "--calib-demos", help="int8 calibration demos (default: the checkpoint's training dataset)."
    ),
    calib_frames: int = typer.Option(256, "--calib-frames", help="int8 calibration windows."),
):
    """Write a checkpoint as a deployable artefact: ONNX graphs, or a lerobot pretrained_model dir."""
    from capfloor.deploy.onnx import export

    if quantize is None:
        typer.echo(f"wrote {export(checkpoint, fmt, out)}")
        return
    if quantize != "int8" or fmt != "onnx":
        raise CapfloorError(f"--quantize {quantize} with --format {fmt} (int8 applies to --format onnx only)")
    from capfloor.deploy.quantize import export_onnx_int8

    typer.echo(f"wrote {export_onnx_int8(checkpoint, out, calib_demos, calib_frames)}")


@app.command("import")
def import_command(
    pretrained: str = typer.Argument(..., help="A lerobot-trained MINERVA's pretrained_model dir."),
    out: str = typer.Option(..., "--out", help="Output checkpoint directory."),
    tasks: str = typer.Option(
        None, "--tasks", help="Number the tasks as this task set does (default: the dataset's task_index)."
    ),
):
    """Convert a lerobot-trained MINERVA (lerobot-train --policy.type=minerva) into a capfloor checkpoint."""
    from capfloor.deploy.lerobot import import_lerobot
    from capfloor.tasksets.registry import get_taskset

    taskset = get_taskset(tasks) if tasks else None
    typer.echo(f"wrote {import_lerobot(pretrained, out, taskset=taskset)}")
