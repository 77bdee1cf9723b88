"""The deployment commands: ``bench``, ``export`` and ``import``."""

from __future__ import annotations

import typer

from capfloor.cli._app import app
from capfloor.common.errors import CapfloorError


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
