"""The commands of the pipeline's stages: ``demos``, ``tasks``, ``train``, ``distill`` and ``eval``."""

from __future__ import annotations

import typer

from capfloor.cli._app import _console, app
from capfloor.common.errors import CapfloorError

# The options `train` and `distill` share (and `eval` its --tasks and --quiet), each declared once;
# typer copies an option before it reads a command's signature, so one object can serve several.
_TASKS = typer.Option("tabletop", "--tasks", help="Task set name (or module:factory).")
_STEPS = typer.Option(2000, "--steps", help="Optimiser steps.")
_BATCH_SIZE = typer.Option(128, "--batch-size", help="Windows per step.")
_LR = typer.Option(1e-4, "--lr", help="Peak AdamW learning rate.")
_DISTILL_WEIGHT = typer.Option(1.0, "--distill-weight", help="Weight of the distillation term.")
_SEED = typer.Option(0, "--seed", help="Seed of initialisation, sampling and noise.")
_DATASET = typer.Option(
    None,
    "--dataset",
    help="LeRobot v3 dataset root or cached repo id (default: the task set's, see `capfloor tasks`; "
    "tabletop's data/tabletop is recorded on first use).",
)
_VIEW_MAP = typer.Option(None, "--view-map", help="Dataset views to ours: 'image2=wrist_image,...'.")
_DEVICE = typer.Option("auto", "--device", help="auto, cpu, cuda or cuda:N.")
_RUN_DIR = typer.Option(..., "--out", help="Run directory (rerun the same command to resume).")
_QUIET = typer.Option(False, "--quiet", help="No progress bar.")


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
        1, "--workers", help="LIBERO: tasks recorded in parallel processes (rerun to resume a cut-off run)."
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
    if ts.make_demo_source is not None:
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
    tasks: str = _TASKS,
    model: str = typer.Option("minerva-0.5m", "--model", help="Preset name or a YAML MinervaConfig file."),
    head: str = typer.Option(None, "--head", help="l1 or flow (default: the preset's)."),
    steps: int = _STEPS,
    batch_size: int = _BATCH_SIZE,
    lr: float = _LR,
    teacher: str = typer.Option(None, "--teacher", help="Checkpoint to distil from (frozen)."),
    distill_weight: float = _DISTILL_WEIGHT,
    seed: int = _SEED,
    dataset: str = _DATASET,
    view_map: str = _VIEW_MAP,
    device: str = _DEVICE,
    checkpoint_every: int = typer.Option(1000, "--checkpoint-every", help="Steps between checkpoints."),
    out: str = _RUN_DIR,
    quiet: bool = _QUIET,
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
    from capfloor.configs.train import TrainConfig, build_model_config, camera_pixels
    from capfloor.tasksets.registry import get_taskset

    ts = get_taskset(tasks)
    cfg = TrainConfig(
        tasks=tasks,
        dataset=dataset,
        model=build_model_config(model, ts, head=head, resolution=camera_pixels(dataset)),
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
    tasks: str = _TASKS,
    head: str = typer.Option(
        None,
        "--head",
        help="Student head: l1 or flow (default: the teacher's; a YAML STUDENT keeps its own). A flow "
        "student needs a flow teacher; an l1 student learns any teacher's chunks.",
    ),
    steps: int = _STEPS,
    batch_size: int = _BATCH_SIZE,
    lr: float = _LR,
    distill_weight: float = _DISTILL_WEIGHT,
    seed: int = _SEED,
    dataset: str = _DATASET,
    view_map: str = _VIEW_MAP,
    device: str = _DEVICE,
    out: str = _RUN_DIR,
    quiet: bool = _QUIET,
):
    """Train a smaller student from a frozen teacher (flow: velocity distillation; l1: teacher chunks)."""
    from pathlib import Path

    from capfloor.configs.train import TrainConfig, build_model_config, camera_pixels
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
    model = build_model_config(
        student, ts, head=head, base=teacher_policy.config, resolution=camera_pixels(dataset)
    )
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
    tasks: str = _TASKS,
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
    quiet: bool = _QUIET,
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
