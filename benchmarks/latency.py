"""Latency of MINERVA presets per head, runtime and thread count; prints one JSON table.

    python benchmarks/latency.py                       # 0.09M, 0.54M, 0.99M; l1, flow; 1 and 2 threads
    python benchmarks/latency.py --presets minerva-0.5m --heads l1 --runtimes torch onnx --steps 200

Each row is what ``capfloor bench <preset> --head <head> --runtime <runtime> --threads <n> --json``
measures (LIBERO setting: two views, 144 px images centre-cropped to 128, two observation steps,
chunks of 16; one control step = temporal ensembling with incremental encoding). Runtimes:

- ``torch``: the PyTorch policy (eval mode, inference mode: BatchNorm folded into the convs);
- ``onnx``: the policy exported by ``capfloor export --format onnx``, run by ONNX Runtime (intra-op
  threads = the thread count, graph optimisation level ALL, fp32);
- ``onnx-generic``: the same export with the task-generic encoder only (``encode.onnx``, FiLM in the
  graph), the baseline of the per-task ``encode_task.onnx`` that ``onnx`` runs;
- ``openvino``: the same ONNX graphs compiled by OpenVINO for the CPU (latency hint, one stream),
  measured to decide whether to offer it (skipped when ``openvino`` is not installed).

Every row runs in this one process, runtimes interleaved per (preset, head, threads), so their ratios
are comparable even when other work shares the CPU; the load average before and after each row is
recorded beside it, and ``ratios`` gives torch ms / runtime ms per (preset, head, threads).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

DEFAULT_PRESETS = ("minerva-0.09m", "minerva-0.5m", "minerva-1m")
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
    from capfloor.bench import make_runtime
    from minerva_models.onnx_policy import OnnxPolicy

    runner = OnnxPolicy(make_runtime("onnx", policy, threads, onnx_dir).path, threads, use_task_graph=False)
    for name, graph in runner.manifest["graphs"].items():
        if name != "encode_task":  # the task-generic graphs (the per-task swap is ONNX Runtime's)
            runner._sessions[name] = _OpenVinoSession(runner.path / graph["file"], threads)  # benchmark-only
    return runner


def _onnx_generic_runtime(policy, threads: int, onnx_dir: Path | None):
    """The same export run with the task-generic ``encode.onnx`` only (FiLM inside the graph): the
    baseline that ``encode_task.onnx`` is measured against."""
    from capfloor.bench import make_runtime
    from minerva_models.onnx_policy import OnnxPolicy

    runner = make_runtime("onnx", policy, threads, onnx_dir)
    return OnnxPolicy(runner.path, threads=threads, use_task_graph=False)


def main(argv: list[str] | None = None) -> dict:
    from capfloor.bench import tune_process

    tuned = tune_process()  # before torch is imported, so the OpenMP setting takes effect
    import warnings

    warnings.filterwarnings("ignore")  # the exporter's deprecation chatter would bury the table
    from capfloor.bench import RUNTIMES, bench_policy, resolve_policy
    from capfloor.export import export_onnx_policy

    RUNTIMES.setdefault("onnx-generic", _onnx_generic_runtime)
    try:
        import openvino  # noqa: F401

        RUNTIMES.setdefault("openvino", _openvino_runtime)
        have_openvino = True
    except ImportError:
        have_openvino = False
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="*", default=list(DEFAULT_PRESETS))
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

    rows, ratios = [], {}
    with tempfile.TemporaryDirectory(prefix="capfloor-latency-") as tmp:
        for name in args.presets:
            for head in args.heads:
                policy, _ = resolve_policy(name, head=head)
                onnx_dir = None
                if any(r != "torch" for r in args.runtimes):
                    onnx_dir = export_onnx_policy(policy, Path(tmp) / f"{name}-{head}")
                for threads in args.threads:
                    ms = {}
                    for runtime in args.runtimes:
                        load_before = os.getloadavg()[0]
                        r = bench_policy(
                            policy, threads=threads, steps=args.steps, runtime=runtime, onnx_dir=onnx_dir
                        )
                        row = {"preset": name, "head": head, "runtime": runtime, "threads": threads}
                        row.update({k: r[k] for k in KEYS})
                        row["load_avg_before"] = round(load_before, 2)
                        row["load_avg_after"] = round(os.getloadavg()[0], 2)
                        rows.append(row)
                        ms[runtime] = r["ms_per_control_step"]
                        print(
                            f"{name} {head} {runtime} {threads}t: {r['ms_per_control_step']:.2f} ms/step "
                            f"(cpu {r['cpu_ms_per_control_step']:.2f}, "
                            f"encode {r['ms_encode_newest_frame']:.2f}, "
                            f"head {r['ms_head']:.2f}; "
                            f"load {row['load_avg_before']})",
                            file=sys.stderr,
                        )
                    if "torch" in ms:
                        key = f"{name}/{head}/{threads}t"
                        ratios[key] = {rt: round(ms["torch"] / v, 3) for rt, v in ms.items() if rt != "torch"}
    out = {"cpus": os.cpu_count(), "steps": args.steps, **tuned, "rows": rows, "speedup_over_torch": ratios}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
