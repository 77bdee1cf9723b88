"""Latency of MINERVA presets per head, runtime and thread count; prints one JSON table.

    python benchmarks/latency.py                       # every preset; l1, flow; 1 and 2 threads
    python benchmarks/latency.py --runtimes onnx onnx-int8          # int8 against fp32, every preset
    python benchmarks/latency.py --presets minerva-0.5m --heads l1 --runtimes torch onnx --steps 200

Each row is what ``capfloor bench <preset> --head <head> --runtime <runtime> --threads <n> --json``
measures (LIBERO setting: two views, 144 px images centre-cropped to 128, two observation steps,
chunks of 16; one control step = temporal ensembling with incremental encoding). Runtimes:

- ``torch``: the PyTorch policy (eval mode, inference mode: BatchNorm folded into the convs);
- ``onnx``: the policy exported by ``capfloor export --format onnx``, run by ONNX Runtime (intra-op
  threads = the thread count, graph optimisation level ALL, fp32);
- ``onnx-int8``: that export quantized to int8 (``minerva_models.onnx_quantize``; QDQ, u8 activations,
  s8 weights), calibrated on random frames, which sets its ranges but not its cost;
- ``onnx-generic``: the same export with the task-generic encoder only (``encode.onnx``, FiLM in the
  graph), the baseline of the per-task ``encode_task.onnx`` that ``onnx`` runs;
- ``openvino``: the same ONNX graphs compiled by OpenVINO for the CPU (latency hint, one stream),
  measured to decide whether to offer it (skipped when ``openvino`` is not installed).

Each row runs in a fresh process of its own (the export is shared): thread pools of an earlier row
(torch's OpenMP workers, ONNX Runtime's pools) would otherwise still spin on the cores the next row
needs; two threads were measured slower than one that way. Runtimes follow each other per (preset,
head, threads), so their ratios compare rows taken minutes apart at most; the load average before and
after each row is recorded beside it. ``speedup_over_torch`` gives torch ms / runtime ms per (preset,
head, threads), and ``int8_vs_fp32`` the ``onnx-int8`` step over the ``onnx`` step, in wall and in CPU
time (the CPU ratio is the one to read on a loaded machine).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

KEYS = (
    "ms_per_control_step",
    "ms_per_control_step_p10",
    "ms_per_control_step_p90",
    "cpu_ms_per_control_step",
    "ms_per_control_step_full",
    "ms_encode_newest_frame",
    "ms_head",
    "ms_per_chunk",
    "params_total",
    "peak_mem_mb",
    "weights_mb",
)


class _OpenVinoSession:
    """One ONNX graph compiled by OpenVINO, with ONNX Runtime's ``run(None, feeds)`` call."""

    def __init__(self, path: Path, threads: int):
        import openvino as ov

        core = ov.Core()
        config = {"INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        self._compiled = core.compile_model(core.read_model(str(path)), "CPU", config)
        self._request = self._compiled.create_infer_request()

    def run(self, _outputs, feeds: dict):
        result = self._request.infer(feeds)
        # the request reuses its output buffers, and the executor keeps earlier steps' features
        return [result[out].copy() for out in self._compiled.outputs]


def _openvino_runtime(policy, threads: int, onnx_dir: Path | None):
    from capfloor.deploy.bench import make_runtime
    from minerva_models.onnx_policy import OnnxPolicy

    runner = OnnxPolicy(make_runtime("onnx", policy, threads, onnx_dir).path, threads, use_task_graph=False)
    for name, graph in runner.manifest["graphs"].items():
        if name != "encode_task":  # the task-generic graphs (the per-task swap is ONNX Runtime's)
            runner._sessions[name] = _OpenVinoSession(runner.path / graph["file"], threads)  # benchmark-only
    return runner


def _onnx_generic_runtime(policy, threads: int, onnx_dir: Path | None):
    """The same export run with the task-generic ``encode.onnx`` only (FiLM inside the graph): the
    baseline that ``encode_task.onnx`` is measured against."""
    from capfloor.deploy.bench import make_runtime
    from minerva_models.onnx_policy import OnnxPolicy

    runner = make_runtime("onnx", policy, threads, onnx_dir)
    return OnnxPolicy(runner.path, threads=threads, use_task_graph=False)


def _register_runtimes() -> bool:
    """Add the benchmark-only runtimes; returns whether OpenVINO is installed."""
    from capfloor.deploy.bench import RUNTIMES

    RUNTIMES.setdefault("onnx-generic", _onnx_generic_runtime)
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    RUNTIMES.setdefault("openvino", _openvino_runtime)
    return True


def _row(spec: dict) -> dict:
    """One row, measured in this fresh process; ``spec``: preset, head, runtime, threads, steps, onnx_dir."""
    from capfloor.deploy.bench import bench_policy, resolve_policy, torch_threads

    _register_runtimes()
    torch_threads(spec["runtime"], spec["threads"])
    policy, _ = resolve_policy(spec["preset"], head=spec["head"])
    load_before = os.getloadavg()[0]
    r = bench_policy(
        policy,
        threads=spec["threads"],
        steps=spec["steps"],
        runtime=spec["runtime"],
        onnx_dir=spec["onnx_dir"],
    )
    row = {k: spec[k] for k in ("preset", "head", "runtime", "threads")}
    row.update({k: r[k] for k in KEYS})
    row["load_avg_before"] = round(load_before, 2)
    row["load_avg_after"] = round(os.getloadavg()[0], 2)
    return row


def _measured_row(spec: dict) -> dict:
    """One row in a fresh process of its own (module docstring), echoed to stderr as it ends."""
    done = subprocess.run(
        [sys.executable, __file__, "--row", json.dumps(spec)], capture_output=True, text=True, check=True
    )
    row = json.loads(done.stdout.strip().splitlines()[-1])
    print(
        f"{row['preset']} {row['head']} {row['runtime']} {row['threads']}t: "
        f"{row['ms_per_control_step']:.2f} ms/step (cpu {row['cpu_ms_per_control_step']:.2f}, "
        f"encode {row['ms_encode_newest_frame']:.2f}, head {row['ms_head']:.2f}; "
        f"load {row['load_avg_before']})",
        file=sys.stderr,
    )
    return row


def ratios(rows: list[dict]) -> tuple[dict, dict]:
    """``speedup_over_torch`` {preset/head/Nt: {runtime: torch ms / its ms}} and ``int8_vs_fp32``
    {preset/head/Nt: {"wall": int8 ms / onnx ms, "cpu": the same in CPU time}}, where both ran."""
    by_key: dict[str, dict[str, dict]] = {}
    for row in rows:
        by_key.setdefault(f"{row['preset']}/{row['head']}/{row['threads']}t", {})[row["runtime"]] = row
    speedup, int8 = {}, {}
    for key, rts in by_key.items():
        if "torch" in rts:
            torch_ms = rts["torch"]["ms_per_control_step"]
            speedup[key] = {
                rt: round(torch_ms / r["ms_per_control_step"], 3) for rt, r in rts.items() if rt != "torch"
            }
        if "onnx" in rts and "onnx-int8" in rts:
            q, f = rts["onnx-int8"], rts["onnx"]
            int8[key] = {
                "wall": round(q["ms_per_control_step"] / f["ms_per_control_step"], 3),
                "cpu": round(q["cpu_ms_per_control_step"] / f["cpu_ms_per_control_step"], 3),
            }
    return speedup, int8


def main(argv: list[str] | None = None) -> dict:
    from capfloor.deploy.bench import tune_process

    tuned = tune_process()  # before torch is imported; the rows' processes inherit the setting
    import warnings

    warnings.filterwarnings("ignore")  # the exporter's deprecation chatter would bury the table
    if argv is None and len(sys.argv) == 3 and sys.argv[1] == "--row":  # a row's own process
        print(json.dumps(_row(json.loads(sys.argv[2]))))
        return {}
    import torch

    from capfloor.deploy.bench import RUNTIMES, resolve_policy
    from capfloor.deploy.onnx import export_onnx_policy
    from minerva_models import PRESETS

    # this process only exports and waits: with OMP_WAIT_POLICY=ACTIVE a second OpenMP thread of its
    # own would spin through every row on a core the row needs
    torch.set_num_threads(1)

    have_openvino = _register_runtimes()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="*", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--heads", nargs="*", default=["l1", "flow"], choices=["l1", "flow"])
    parser.add_argument(
        "--runtimes",
        nargs="*",
        default=["torch", "onnx", "onnx-generic"] + (["openvino"] if have_openvino else []),
    )
    parser.add_argument("--threads", nargs="*", type=int, default=[1, 2])
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args(argv)
    unknown = [r for r in args.runtimes if r not in RUNTIMES]
    if unknown:
        parser.error(f"unknown runtimes {unknown} (have {list(RUNTIMES)})")

    rows = []
    with tempfile.TemporaryDirectory(prefix="capfloor-latency-") as tmp:
        for name in args.presets:
            for head in args.heads:
                onnx_dir = None
                if any(r != "torch" for r in args.runtimes):
                    policy, _ = resolve_policy(name, head=head)
                    onnx_dir = str(export_onnx_policy(policy, Path(tmp) / f"{name}-{head}"))
                for threads in args.threads:
                    for runtime in args.runtimes:
                        spec = {"preset": name, "head": head, "runtime": runtime, "threads": threads}
                        rows.append(_measured_row({**spec, "steps": args.steps, "onnx_dir": onnx_dir}))
    speedup, int8 = ratios(rows)
    out = {"cpus": os.cpu_count(), "steps": args.steps, **tuned, "rows": rows}
    out.update(speedup_over_torch=speedup, int8_vs_fp32=int8)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
