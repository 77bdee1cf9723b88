"""``capfloor bench``: what one MINERVA policy costs to deploy.

Reports the parameter counts (total = inference parameters, vision, head), the latency of one control
step when replanning every step with temporal ensembling (with incremental encoding, and re-encoding
every frame), the latency of one chunk from raw frames, and memory::

    result = bench("minerva-0.5m", head="l1", threads=2)   # dict, the JSON `capfloor bench --json` prints

Timing: frames are random uint8 images already at the policy's ``image_size`` (the centre crop is
part of the step); each phase runs ``warmup`` untimed steps, then ``steps`` timed ones, and reports
the median (``*_p10``/``*_p90`` beside it). On a shared CPU the wall clock includes time the OS gave to
other processes, so the load average before and after is recorded, and ``cpu_ms_*`` gives the
median CPU time of the calling thread (on one thread: the latency an idle machine would show).

Two process-level settings matter a lot and are applied here (``tune=True``): the OpenMP wait
policy (set only if the caller has not set it and torch is not yet imported), and glibc malloc
thresholds that keep freed feature maps in the heap instead of returning them to the OS (otherwise
every ~1 MB activation is a fresh ``mmap`` and page faults dominate the early CNN stages). On an idle
machine (1-minute load average under half the cores) worker threads spin between the ~100 small ops
of a step (``OMP_WAIT_POLICY=ACTIVE``): measured here, the 0.54M preset's L1 step at 2 threads takes
6.2 ms spinning against 26 ms sleeping (each op pays a futex wake-up). On a loaded machine they sleep
(``PASSIVE``), because spinning threads then steal the cores other processes need. A robot
controller owns its CPU: set ``OMP_WAIT_POLICY=ACTIVE`` there.
"""

from __future__ import annotations

import ctypes
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError

__all__ = [
    "RUNTIMES",
    "bench",
    "bench_policy",
    "export_bytes",
    "floor_latency",
    "format_result",
    "make_runtime",
    "resolve_policy",
    "torch_threads",
    "tune_process",
]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3


def tune_process() -> dict[str, bool]:
    """Apply the two CPU settings described in the module docstring; returns what took effect."""
    if "OMP_WAIT_POLICY" not in os.environ and "torch" not in sys.modules:
        idle = os.getloadavg()[0] < 0.5 * (os.cpu_count() or 1)
        os.environ["OMP_WAIT_POLICY"] = "ACTIVE" if idle else "PASSIVE"
    malloc = False
    try:
        libc = ctypes.CDLL("libc.so.6")
        malloc = bool(libc.mallopt(_M_MMAP_THRESHOLD, 256 << 20)) and bool(
            libc.mallopt(_M_TRIM_THRESHOLD, 1 << 30)
        )
    except (OSError, AttributeError):  # not glibc
        malloc = False
    return {
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default").upper(),
        "omp_passive": os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE",
        "malloc_tuned": malloc,
    }


def resolve_policy(
    spec: str, head: str | None = None, image_size: int | None = None, crop_size: int | None = None
):
    """A preset name (built with random weights) or a checkpoint directory -> (policy, description)."""
    from minerva_models import PRESETS, MinervaPolicy, get_preset, load_checkpoint

    path = Path(spec)
    if path.is_dir():
        policy, _ = load_checkpoint(path)
        if head is not None and head != policy.config.head:
            raise CapfloorError(
                f"checkpoint {spec!r} has head={policy.config.head!r}, not {head!r} "
                "(drop --head for a checkpoint)"
            )
        if image_size is not None or crop_size is not None:
            raise CapfloorError("--image-size/--crop-size apply to presets only (a checkpoint fixes its own)")
        return policy, f"checkpoint {spec}"
    if spec not in PRESETS:
        raise CapfloorError(
            f"{spec!r} is neither a preset nor a checkpoint directory (presets: {', '.join(PRESETS)})"
        )
    overrides: dict[str, Any] = {}
    if head is not None:
        overrides["head"] = head
    if image_size is not None:
        overrides["image_size"] = image_size
    if crop_size is not None:
        overrides["crop_size"] = crop_size
    return MinervaPolicy(get_preset(spec, **overrides), seed=0), f"preset {spec}"


def _torch_runtime(policy, threads: int, onnx_dir: Path | None):
    return policy


def _onnx_runtime(policy, threads: int, onnx_dir: Path | None):
    """The policy exported to ONNX (into ``onnx_dir``, or a temporary directory removed with the runner)
    and run by ONNX Runtime."""
    import shutil
    import tempfile
    import weakref

    from capfloor.deploy.onnx import export_onnx_policy
    from minerva_models.onnx_policy import OnnxPolicy

    tmp = None
    if onnx_dir is None:
        tmp = tempfile.mkdtemp(prefix="capfloor-onnx-")
        onnx_dir = Path(tmp) / "onnx"
    try:
        if not (onnx_dir / "manifest.json").is_file():
            onnx_dir = export_onnx_policy(policy, onnx_dir)
        runner = OnnxPolicy(onnx_dir, threads=threads)
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    if tmp is not None:  # the runner opens per-task graphs lazily: the files live as long as it does
        weakref.finalize(runner, shutil.rmtree, tmp, True)
    return runner


def _onnx_int8_runtime(policy, threads: int, onnx_dir: Path | None):
    """The fp32 export (as ``onnx``) quantized to int8 into ``<onnx_dir>-int8`` (reused when there),
    calibrated on random frames: a timing of the int8 graphs, whose cost does not depend on the
    ranges. ``capfloor export --quantize int8`` calibrates a deployable export on demos."""
    from capfloor.deploy.quantize import synthetic_calibration
    from minerva_models.onnx_policy import OnnxPolicy
    from minerva_models.onnx_quantize import quantize_export

    fp32 = _onnx_runtime(policy, threads, onnx_dir)
    int8 = fp32.path.parent / f"{fp32.path.name}-int8"
    if not (int8 / "manifest.json").is_file():
        quantize_export(fp32.path, int8, synthetic_calibration(policy.config, fp32.input_size))
    runner = OnnxPolicy(int8, threads=threads)
    runner.fp32_export = fp32  # a temporary export lives as long as its runner: keep both files
    return runner


# runtime name -> (torch policy, threads, ONNX export dir or None) -> what the executors drive
RUNTIMES = {"torch": _torch_runtime, "onnx": _onnx_runtime, "onnx-int8": _onnx_int8_runtime}


def make_runtime(runtime: str, policy, threads: int = 1, onnx_dir: str | Path | None = None):
    """``policy`` (a MinervaPolicy) as run by ``runtime`` (:data:`RUNTIMES`)."""
    if runtime not in RUNTIMES:
        raise CapfloorError(f"unknown runtime {runtime!r} (choose one of {', '.join(RUNTIMES)})")
    return RUNTIMES[runtime](policy, threads, None if onnx_dir is None else Path(onnx_dir))


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except OSError:
        return 0.0


def _timed(fn, steps: int, warmup: int, sync) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    sync()
    wall, cpu = [], []
    rss = 0.0
    for i in range(steps):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        sync()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
        if i < 3:  # resident memory after a step (outside the timed window)
            rss = max(rss, _rss_mb())
    wall.sort()
    return {
        "rss": rss,
        "median": statistics.median(wall) * 1e3,
        "min": wall[0] * 1e3,
        "p10": wall[int(0.1 * (len(wall) - 1))] * 1e3,
        "p90": wall[int(0.9 * (len(wall) - 1))] * 1e3,
        "cpu": statistics.median(cpu) * 1e3,
    }


def torch_threads(runtime: str, threads: int) -> None:
    """Give torch ``threads`` threads when it runs the policy, else one.

    Another runtime owns the threads: torch keeps one for the executor's small ops, since its OpenMP
    workers spinning after each of them would take the cores from ONNX Runtime's pool (2 threads:
    26.8 ms wall for 12.5 ms CPU per step with both pools at 2, measured here). Call it before the
    policy is built: a worker that torch started for the weights' initialisation keeps spinning under
    ``OMP_WAIT_POLICY=ACTIVE`` after the count is lowered."""
    import torch

    torch.set_num_threads(threads if runtime == "torch" else 1)


def bench_policy(
    policy,
    threads: int = 2,
    device: str = "cpu",
    steps: int = 100,
    warmup: int = 10,
    seed: int = 0,
    rss_before_mb: float | None = None,
    runtime: str = "torch",
    onnx_dir: str | Path | None = None,
    frame_size: int | None = None,
) -> dict[str, Any]:
    """Measure ``policy`` run by ``runtime`` (see the module docstring); returns the result dict.

    ``onnx_dir``: an existing ONNX export of ``policy`` to time (runtime ``onnx``; default: export
    into a temporary directory first). ``frame_size``: the camera frames' pixels (default: what the
    runtime takes, i.e. an ONNX export's ``input_size``, else ``config.image_size``)."""
    import torch

    _check_bench_args(threads, device, steps, warmup, runtime)
    cfg = policy.config
    policy, counts, weights_mb, rss0, sync = _set_up(
        policy, threads, device, rss_before_mb, runtime, onnx_dir
    )
    frames = _frames(cfg, frame_size or getattr(policy, "input_size", cfg.image_size), seed)
    results = _time_phases(policy, cfg, frames, device, steps, warmup, seed, sync)
    if device == "cuda":
        peak = torch.cuda.max_memory_allocated() / 2**20
    else:  # resident memory sampled after steps; freed activations stay resident, so this is the peak
        peak = max(0.0, max(r["rss"] for r in results.values()) - rss0)
    out = _result(results, counts, peak, weights_mb)
    out.update(
        {
            "head": cfg.head,
            "flow_steps": cfg.flow_steps if cfg.head == "flow" else 0,
            "image_size": cfg.image_size,
            "crop_size": cfg.crop_size,
            "views": len(cfg.views),
            "n_obs_steps": cfg.n_obs_steps,
            "chunk_size": cfg.chunk_size,
            "threads": threads,
            "device": device,
            "runtime": runtime,
            "steps": steps,
            "torch": torch.__version__,
            "peak_mem_kind": "cuda max_memory_allocated" if device == "cuda" else "process RSS increase",
        }
    )
    return out


def _check_bench_args(threads: int, device: str, steps: int, warmup: int, runtime: str) -> None:
    """Refuse settings :func:`bench_policy` cannot measure, with a one-line error."""
    import torch

    if steps < 1 or warmup < 0:
        raise CapfloorError(f"--steps must be >= 1 and warmup >= 0, got {steps}/{warmup}")
    if threads < 1:
        raise CapfloorError(f"--threads must be >= 1, got {threads}")
    if device == "cuda" and not torch.cuda.is_available():
        raise CapfloorError("CUDA is not available on this machine (use --device cpu)")
    if device not in ("cpu", "cuda"):
        raise CapfloorError(f"--device must be cpu or cuda, got {device!r}")
    if runtime not in RUNTIMES:
        raise CapfloorError(f"unknown runtime {runtime!r} (choose one of {', '.join(RUNTIMES)})")
    if runtime != "torch" and device != "cpu":
        raise CapfloorError(f"--runtime {runtime} runs on the CPU (use --device cpu)")


def _set_up(policy, threads: int, device: str, rss_before_mb: float | None, runtime: str, onnx_dir):
    """Put ``policy`` on ``device`` under ``runtime``; return (what runs it, parameter counts, weights
    MB, resident MB before, the device's sync function)."""
    import torch

    from minerva_models import count_parameters

    torch_threads(runtime, threads)
    rss0 = _rss_mb() if rss_before_mb is None else rss_before_mb
    policy = policy.to(device).eval()
    counts = count_parameters(policy)
    weights_mb = sum(p.numel() * p.element_size() for p in policy.parameters()) / 2**20
    if runtime != "torch":  # the export's own memory is not the runtime's
        policy = make_runtime(runtime, policy, threads, onnx_dir)
        rss0 = max(rss0, _rss_mb())
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()

        def sync():
            torch.cuda.synchronize()
    else:

        def sync():
            return None

    return policy, counts, weights_mb, rss0, sync


def _frames(cfg, size: int, seed: int) -> list[dict[str, Any]]:
    """Eight seeded observations: random ``(size, size, 3)`` uint8 images per view and a state."""
    import numpy as np

    rng = np.random.default_rng(seed)
    frames = [
        {f"observation.images.{v}": rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for v in cfg.views}
        for _ in range(8)
    ]
    for i, f in enumerate(frames):
        f["observation.state"] = rng.normal(size=cfg.state_dim).astype(np.float32) + 0.01 * i
    return frames


def _time_phases(policy, cfg, frames, device: str, steps: int, warmup: int, seed: int, sync):
    """Time each phase (control step with and without incremental encoding, chunk, encode, head) of
    ``policy`` (what runs the model of config ``cfg``)."""
    import numpy as np
    import torch

    from minerva_models import make_executor

    def step_fn(executor):
        counter = {"t": 0}

        def fn():
            executor.act(frames[counter["t"] % len(frames)])
            counter["t"] += 1

        return fn

    results: dict[str, dict[str, float]] = {}
    with torch.inference_mode():
        for name, incremental in (("step", True), ("step_full", False)):
            ex = make_executor("temporal_ensembling", policy, incremental=incremental, seed=seed)
            ex.reset(0)
            results[name] = _timed(step_fn(ex), steps, warmup, sync)
        imgs = torch.from_numpy(
            np.stack(
                [[frames[t][f"observation.images.{v}"] for v in cfg.views] for t in range(cfg.n_obs_steps)]
            )
        ).permute(0, 1, 4, 2, 3)[None]  # (1, T, V, 3, S, S)
        imgs = imgs.to(device)
        state = torch.zeros(1, cfg.n_obs_steps, cfg.state_dim, device=device)
        task = torch.zeros(1, dtype=torch.long, device=device)
        results["chunk"] = _timed(lambda: policy.predict_chunk(imgs, state, task), steps, warmup, sync)
        newest = imgs[:, -1:]
        results["encode"] = _timed(lambda: policy.encode_frames(newest, task), steps, warmup, sync)
        feats = policy.encode_frames(imgs, task)
        results["head"] = _timed(
            lambda: policy.predict_chunk_from_features(feats, state, task), steps, warmup, sync
        )
    return results


def _result(results: dict[str, dict[str, float]], counts: dict[str, int], peak: float, weights_mb: float):
    """The parameter counts, latencies (ms, rounded) and memory of the result dict."""
    out: dict[str, Any] = {
        "params_total": counts["total"],
        "params_vision": counts["vision"],
        "params_head": counts["head"],
        "params_conditioning": counts["conditioning"],
        "params_progress_training_only": counts["progress"],
        "ms_per_control_step": round(results["step"]["median"], 3),
        "ms_per_control_step_full": round(results["step_full"]["median"], 3),
        "ms_per_chunk": round(results["chunk"]["median"], 3),
        "ms_encode_newest_frame": round(results["encode"]["median"], 3),
        "ms_head": round(results["head"]["median"], 3),
        "incremental_speedup": round(results["step_full"]["median"] / results["step"]["median"], 3),
        "peak_mem_mb": round(peak, 2),
        "weights_mb": round(weights_mb, 3),
    }
    for key, name in (("step", "control_step"), ("step_full", "control_step_full"), ("chunk", "chunk")):
        out[f"ms_per_{name}_min"] = round(results[key]["min"], 3)
        out[f"ms_per_{name}_p10"] = round(results[key]["p10"], 3)
        out[f"ms_per_{name}_p90"] = round(results[key]["p90"], 3)
        out[f"cpu_ms_per_{name}"] = round(results[key]["cpu"], 3)
    out["cpu_ms_encode_newest_frame"] = round(results["encode"]["cpu"], 3)
    out["cpu_ms_head"] = round(results["head"]["cpu"], 3)
    return out


def bench(
    spec: str,
    head: str | None = None,
    threads: int = 2,
    device: str = "cpu",
    steps: int = 100,
    warmup: int = 10,
    image_size: int | None = None,
    crop_size: int | None = None,
    tune: bool = True,
    compile_model: bool = False,
    runtime: str = "torch",
) -> dict[str, Any]:
    """Build or load ``spec`` (preset name or checkpoint dir) and measure it, run by ``runtime``;
    ``compile_model`` runs the PyTorch encoder and head through ``torch.compile``
    (:meth:`MinervaPolicy.compile_hot_paths`), compiled during the warm-up steps."""
    tuned = (
        tune_process()
        if tune
        else {"omp_wait_policy": "untouched", "omp_passive": False, "malloc_tuned": False}
    )
    load_before = os.getloadavg()[0]
    import minerva_models  # noqa: F401  (torch's own footprint is not the policy's)

    rss0 = _rss_mb()
    torch_threads(runtime, threads)
    policy, source = resolve_policy(spec, head, image_size, crop_size)
    if compile_model:
        if runtime != "torch":
            raise CapfloorError(f"--compile applies to the torch runtime, not {runtime!r} (drop one)")
        policy.compile_hot_paths()
    out = {"policy": source, "compiled": compile_model}
    out.update(bench_policy(policy, threads, device, steps, warmup, rss_before_mb=rss0, runtime=runtime))
    out.update({"load_avg_before": round(load_before, 2), "load_avg_after": round(os.getloadavg()[0], 2)})
    out.update(tuned)
    return out


def export_bytes(path: str | Path) -> int | None:
    """The bytes of the files under ``path`` (an export directory, or one file); None if it is gone."""
    path = Path(path)
    if path.is_file():
        return path.stat().st_size
    if not path.is_dir():
        return None
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _int8_export_is_current(checkpoint_dir: Path, int8_dir: Path, source: Path, windows: int) -> bool:
    """Whether ``int8_dir`` is an int8 export of these weights, calibrated on ``windows`` windows of
    the demos at ``source``."""
    from capfloor.deploy.onnx import onnx_export_is_current

    if not onnx_export_is_current(checkpoint_dir, int8_dir):
        return False
    try:
        calib = json.loads((int8_dir / "manifest.json").read_text())["quantization"]["calibration"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return calib.get("source") == str(source) and calib.get("windows") == windows


def _floor_exports(
    checkpoint_dir: Path,
    out_dir: Path,
    quantize: str | None,
    calib_demos: str | Path | None,
    calib_frames: int,
) -> tuple[Path, Path | None]:
    """The floor's fp32 export ``out_dir/onnx`` and (``quantize="int8"``) its int8 one
    ``out_dir/onnx-int8``, each made only where no export of the same weights (and calibration) is
    there; returns both dirs (None for int8 when not asked)."""
    from capfloor.deploy.onnx import export_onnx, onnx_export_is_current

    onnx_dir = out_dir / "onnx"
    int8_dir = out_dir / f"{onnx_dir.name}-int8"  # where the onnx-int8 runtime looks for it
    calibration = None
    if quantize == "int8":  # the demos are read (or refused) before the slow export
        from capfloor.deploy.quantize import calibration_from_demos

        calibration = calibration_from_demos(checkpoint_dir, calib_demos, calib_frames)
    if not onnx_export_is_current(checkpoint_dir, onnx_dir):  # a report run again does not re-export
        export_onnx(checkpoint_dir, onnx_dir)
    if calibration is None:
        return onnx_dir, None
    if not _int8_export_is_current(checkpoint_dir, int8_dir, Path(calibration.source), len(calibration)):
        from minerva_models.onnx_quantize import quantize_export

        quantize_export(onnx_dir, int8_dir, calibration)
    return onnx_dir, int8_dir


def floor_latency(
    checkpoint_dir: str | Path,
    out_dir: str | Path,
    threads: tuple[int, ...] = (1, 2),
    steps: int = 100,
    warmup: int = 10,
    quantize: str | None = None,
    calib_demos: str | Path | None = None,
    calib_frames: int = 256,
) -> dict[str, Any]:
    """What a search's floor checkpoint costs to run: export it to ONNX into ``out_dir/onnx`` (unless
    an export of the same weights is there already) and time
    one control step (temporal ensembling, incremental encoding) with PyTorch and ONNX Runtime at each
    thread count, side by side in this process. ``quantize="int8"``: also quantize that export into
    ``out_dir/onnx-int8``, calibrated on ``calib_frames`` windows of ``calib_demos`` (default: the
    demos the checkpoint was trained on; :func:`capfloor.deploy.quantize.calibration_from_demos`), and
    time it as runtime ``onnx-int8``.

    Returns ``{"checkpoint", "onnx_export", "threads", "steps", "params_total", "head",
    "ms_per_control_step": {runtime: {str(threads): ms}}, "cpu_ms_per_control_step": (same shape),
    "onnx_speedup": {str(threads): torch ms / onnx ms}, "bytes": {"checkpoint": model.safetensors,
    "onnx": the fp32 export's files}, "load_avg_before", "load_avg_after", "omp_wait_policy"}``; with
    int8 also ``"onnx_int8_export"``, ``"int8_calibration"`` (the manifest's), ``bytes["onnx-int8"]``
    and ``"int8_vs_fp32"`` ({str(threads): int8 ms / onnx ms}). A process that imported torch before
    keeps its OpenMP wait policy.
    """
    if quantize not in (None, "int8"):
        raise CapfloorError(f"quantize={quantize!r} (int8, or None for fp32 only)")
    tuned = tune_process()
    from minerva_models import load_checkpoint

    checkpoint_dir, out_dir = Path(checkpoint_dir), Path(out_dir)
    if not checkpoint_dir.is_dir():
        raise CapfloorError(f"floor checkpoint {str(checkpoint_dir)!r} is not a directory (train it first)")
    onnx_dir, int8_dir = _floor_exports(checkpoint_dir, out_dir, quantize, calib_demos, calib_frames)
    runtimes = ("torch", "onnx") + (("onnx-int8",) if int8_dir is not None else ())
    policy, _ = load_checkpoint(checkpoint_dir)
    # both runtimes see frames at the camera's resolution (the export's input size)
    frame_size = json.loads((onnx_dir / "manifest.json").read_text())["input_size"]
    load_before = os.getloadavg()[0]
    ms: dict[str, dict[str, float]] = {}
    cpu_ms: dict[str, dict[str, float]] = {}
    result: dict[str, Any] = {}
    for n in threads:
        for runtime in runtimes:  # interleaved, so a change of machine load hits every one
            result = bench_policy(
                policy, n, "cpu", steps, warmup, runtime=runtime, onnx_dir=onnx_dir, frame_size=frame_size
            )
            ms.setdefault(runtime, {})[str(n)] = result["ms_per_control_step"]
            cpu_ms.setdefault(runtime, {})[str(n)] = result["cpu_ms_per_control_step"]
    out: dict[str, Any] = {
        "checkpoint": str(checkpoint_dir),
        "onnx_export": str(onnx_dir),
        "threads": list(threads),
        "steps": steps,
        "params_total": result.get("params_total"),
        "head": policy.config.head,
        "frame_size": frame_size,
        "ms_per_control_step": ms,
        "cpu_ms_per_control_step": cpu_ms,
        "onnx_speedup": {k: round(ms["torch"][k] / ms["onnx"][k], 3) for k in ms["torch"]},
        "bytes": {
            "checkpoint": export_bytes(checkpoint_dir / "model.safetensors"),
            "onnx": export_bytes(onnx_dir),
        },
        "load_avg_before": round(load_before, 2),
        "load_avg_after": round(os.getloadavg()[0], 2),
        "omp_wait_policy": tuned["omp_wait_policy"],
    }
    if int8_dir is not None:
        out["onnx_int8_export"] = str(int8_dir)
        out["int8_calibration"] = json.loads((int8_dir / "manifest.json").read_text())["quantization"][
            "calibration"
        ]
        out["bytes"]["onnx-int8"] = export_bytes(int8_dir)
        out["int8_vs_fp32"] = {k: round(ms["onnx-int8"][k] / ms["onnx"][k], 3) for k in ms["onnx"]}
    return out


def format_result(result: dict[str, Any]) -> str:
    """A short human-readable summary (the CLI prints it without --json)."""
    r = result
    lines = [
        f"{r['policy']} ({r['head']} head, {r['views']} views, {r['crop_size']} px crops, "
        f"{r['threads']} threads, {r['device']}, {r.get('runtime', 'torch')} runtime)",
        f"  params  total {r['params_total']:,}  vision {r['params_vision']:,}  head {r['params_head']:,}"
        f"  (progress head {r['params_progress_training_only']:,}, training only)",
        f"  control step (temporal ensembling, replan every step): {r['ms_per_control_step']:.2f} ms"
        f"  [p10 {r['ms_per_control_step_p10']:.2f}, p90 {r['ms_per_control_step_p90']:.2f}]",
        f"  control step re-encoding every frame: {r['ms_per_control_step_full']:.2f} ms"
        f"  (incremental encoding: {r['incremental_speedup']:.2f}x faster)",
        f"  chunk from raw frames: {r['ms_per_chunk']:.2f} ms  (encode newest frame "
        f"{r['ms_encode_newest_frame']:.2f} ms, head {r['ms_head']:.2f} ms)",
        f"  memory: {r['peak_mem_mb']:.1f} MB peak ({r['peak_mem_kind']}), weights {r['weights_mb']:.2f} MB",
        f"  load average {r['load_avg_before']} -> {r['load_avg_after']} on {os.cpu_count()} CPUs",
    ]
    return "\n".join(lines)
