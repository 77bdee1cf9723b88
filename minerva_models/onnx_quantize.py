"""Static int8 quantization of an ONNX export (``capfloor export --format onnx --quantize int8``).

    calib = CalibrationSet(images, state, task_index, source="data/tabletop")   # see the class
    quantize_export("export/onnx", "export/onnx-int8", calib)                  # -> the int8 directory

The int8 directory has the fp32 export's files, graphs and manifest layout, so
:class:`minerva_models.onnx_policy.OnnxPolicy` runs it unchanged, with the same executors. Each graph
is quantized by ONNX Runtime's ``quantize_static`` in QDQ form (QuantizeLinear/DequantizeLinear pairs
that the CPU provider fuses into QLinearConv, QLinearMatMul, ...), with MinMax ranges from the
calibration set run through the fp32 graphs:

- ``encode.onnx``: the calibration frames with their task ids.
- ``chunk.onnx``: the fp32 encoder's features of those frames, with their raw states and task ids
  (flow: initial noise at the model's temperature, inpainting weight 0, i.e. plain sampling).
- ``encode_task.onnx``: each task's folded FiLM weights swapped in and calibrated on that task's frames
  (all frames for a task without any); the ranges are merged over tasks, so every task's graph uses
  the same activation scales, and each task's weights are quantized with them. ``encode_task.npz``
  then holds every task's row of each initialiser that differs between tasks (the int8 depthwise
  weights, their scales, the int32 biases), which the runtime swaps in as it swaps the fp32 ones.

What is int8 and what stays fp32 (chosen by measurement; ``benchmarks/latency.py`` and
``tests/capfloor/test_quantize.py``, 2-core AMD EPYC with AVX2 and no VNNI):

- Only Conv, MatMul and Gemm are quantized (:data:`QUANTIZED_OPS`); everything between them stays
  fp32: SiLU, LayerNorm, the spatial softmax, the AdaLN modulation arithmetic, the input
  normalisation and the action un-normalisation, and the flow head's Euler integrator and inpainting.
  Quantizing those elementwise ops only adds QuantizeLinear/DequantizeLinear pairs around them.
- The head's last layer (the Linear that writes the actions; for flow, every unrolled step's velocity
  layer) stays fp32 (:func:`head_output_nodes`): it is the only layer whose error goes straight into
  the action, and it is a 7-wide matmul (keeping it fp32 costs little; not timed apart).
- Besides, the head layers whose int8 error on the calibration set is largest are kept fp32, at most
  three weight groups, each only if keeping it alone cuts the head's mean error by 20%
  (:func:`_sensitive_nodes`; the measurement goes into the manifest). A group is one Linear weight,
  shared by a flow head's unrolled steps; products of two activations (attention) are no candidates.
  That costs one quantization of the chunk graph per group: 39 for the 5M flow head, 3.7 minutes of
  the 5M flow export's quantization (one core). On the tiny test policy one
  AdaLN-modulated channel-MLP input once carried most of the error (mean |int8 - fp32| of the
  normalised actions over 200 demo steps 0.055 with only the output layer fp32, within the test's
  0.03 after, on the AVX2 host); on a Zen 5 host (AVX-512 VNNI) with a fresh install of 2026-12-25
  its all-int8 error is 0.020 and no layer passes the bar (the same with ONNX Runtime 1.30 to 1.32 and
  onnx 1.23 or 1.24; CPU or other packages, the cause is not isolated), so the test plants an outlier
  weight whose layer must be kept (0.143 to 0.021 there).
- Activations uint8 (asymmetric), weights int8 (symmetric): MLAS's x86 int8 kernels are u8 x s8;
  s8 activations ran the 0.54M encoder about 2x slower here.
- Per-tensor weight scales by default. Per-channel is a setting (``per_channel=True``); measured on
  the 0.54M encoder it ran 2-8% slower and gave about the same error (0.053 vs 0.055 mean, above).
- The depthwise convs are int8 too: kept fp32 (the simpler per-task table), the encoder ran slower
  still (4.4 vs 3.8 ms at 1 thread), from the extra layout transposes and Q/DQ pairs between them.

On this CPU the int8 encoder is not faster than the fp32 one: ONNX Runtime's profile of the 0.54M
``encode_task.onnx`` (one frame pair, 1 thread) gives 2.58 ms in 52 QLinearConv against 2.45 ms in
the fp32 NCHWc Conv (AVX2 without VNNI has no fast int8 dot product), and the SiLU after each conv,
fused into the fp32 conv's pass (QuickGelu, 0.79 ms), becomes DequantizeLinear + Sigmoid + Mul +
QuantizeLinear (2.4 ms): 5.6 ms of kernels against 3.5.
"""

from __future__ import annotations

import contextlib
import json
import logging
import shutil
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from minerva_models.errors import MinervaError

__all__ = [
    "QUANTIZED_OPS",
    "CalibrationSet",
    "QuantizeSettings",
    "head_output_nodes",
    "quantize_export",
]

QUANTIZED_OPS = ("Conv", "MatMul", "Gemm")
_TYPES = {"uint8": "QUInt8", "int8": "QInt8"}


@dataclass(frozen=True)
class QuantizeSettings:
    """How the graphs are quantized; recorded in the int8 manifest's ``quantization``.

    Attributes:
        per_channel: one weight scale per output channel (True) or per tensor (False, the default:
            faster here and as close to fp32 in the parity test; see the module docstring).
        activation_type: ``uint8`` (default; MLAS's x86 kernels take u8 activations) or ``int8``.
        weight_type: ``int8`` (default) or ``uint8``.
        head_output_fp32: keep the head's last layer fp32 (:func:`head_output_nodes`; default True).
        sensitive_fp32: also keep fp32 the head layers whose int8 error is largest on the calibration
            set (measured per layer; :func:`_sensitive_nodes`; default True).
        batch: calibration windows per run of a graph (memory only; ranges do not depend on it).
    """

    per_channel: bool = False
    activation_type: str = "uint8"
    weight_type: str = "int8"
    head_output_fp32: bool = True
    sensitive_fp32: bool = True
    batch: int = 32

    def __post_init__(self) -> None:
        for name in ("activation_type", "weight_type"):
            if getattr(self, name) not in _TYPES:
                raise MinervaError(f"{name}={getattr(self, name)!r} must be one of {', '.join(_TYPES)}")
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise MinervaError(f"batch={self.batch!r} must be an integer >= 1")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class CalibrationSet:
    """Observation windows to calibrate on, as a control loop feeds them to the graphs.

    Attributes:
        images: uint8 ``(N, T, V, 3, S, S)``, T = ``n_obs_steps`` frames (oldest first), S = the export's
            ``input_size``, views in the export's order.
        state: float32 ``(N, T, state_dim)``, raw (the graphs normalise).
        task_index: int64 ``(N,)``, the policy's task ids.
        source: where the windows came from (a dataset root), recorded in the manifest.
    """

    images: np.ndarray
    state: np.ndarray
    task_index: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        self.images = np.ascontiguousarray(self.images, dtype=np.uint8)
        self.state = np.ascontiguousarray(self.state, dtype=np.float32)
        self.task_index = np.ascontiguousarray(self.task_index, dtype=np.int64).reshape(-1)
        n = len(self.task_index)
        if n == 0:
            raise MinervaError("the calibration set is empty (pass at least one observation window)")
        if self.images.ndim != 6 or self.images.shape[0] != n or self.state.shape[:1] != (n,):
            raise MinervaError(
                f"calibration images {self.images.shape}, state {self.state.shape} and task ids ({n},) "
                "must be (N, T, V, 3, S, S), (N, T, state_dim) and (N,)"
            )

    def __len__(self) -> int:
        return len(self.task_index)

    def check(self, cfg, input_size: int) -> None:
        """Refuse windows that do not fit an export of ``cfg`` taking ``input_size`` px frames."""
        t, v = cfg.n_obs_steps, cfg.n_views
        want = (t, v, 3, input_size, input_size)
        if self.images.shape[1:] != want or self.state.shape[1:] != (t, cfg.state_dim):
            raise MinervaError(
                f"calibration images {self.images.shape[1:]} / state {self.state.shape[1:]} per window do "
                f"not fit the export: it takes {want} / {(t, cfg.state_dim)}"
            )
        if self.task_index.min() < 0 or self.task_index.max() >= cfg.n_tasks:
            raise MinervaError(f"calibration task ids must lie in 0..{cfg.n_tasks - 1}")


class _Feeds:
    """ONNX Runtime's ``CalibrationDataReader`` protocol over a list of feed dicts."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]):
        self._feeds = feeds
        self._next = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._next, None)

    def __len__(self) -> int:
        return len(self._feeds)

    def rewind(self) -> None:
        self._next = iter(self._feeds)


def _batches(n: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


_LAYOUT_OPS = ("Transpose", "Reshape", "Squeeze", "Unsqueeze", "Cast", "Identity")


def _weight_of(node, producer: dict, inits: set[str]) -> str | None:
    """The initialiser a MatMul/Gemm multiplies by, followed back through layout ops (the exporter
    feeds most Linear weights through a Transpose); None for a product of two activations (attention's
    scores and their weighted sum)."""
    name = node.input[1] if len(node.input) > 1 else ""
    for _ in range(8):
        if name in inits:
            return name
        src = producer.get(name)
        if src is None or src.op_type not in _LAYOUT_OPS:
            return None
        name = src.input[0]
    return None


def head_output_nodes(model) -> list[str]:
    """Names of the MatMul/Gemm nodes that write the chunk graph's actions: the first weighted ops met
    walking back from ``action_normalized`` (for flow, the last Euler step's velocity layer), and every
    other node that uses the same weights (the velocity layer of the other unrolled steps)."""
    producer = {out: node for node in model.graph.node for out in node.output}
    inits = {init.name for init in model.graph.initializer}
    outputs = [o.name for o in model.graph.output if o.name == "action_normalized"] or [
        o.name for o in model.graph.output
    ]
    weights: set[str] = set()
    seen: set[str] = set()
    todo = list(outputs)
    while todo:
        node = producer.get(todo.pop())
        if node is None or node.name in seen:
            continue
        seen.add(node.name)
        weight = _weight_of(node, producer, inits) if node.op_type in ("MatMul", "Gemm") else None
        if weight is not None:
            weights.add(weight)
            continue
        todo.extend(node.input)
    return [
        n.name
        for n in model.graph.node
        if n.op_type in ("MatMul", "Gemm") and _weight_of(n, producer, inits) in weights
    ]


def _weight_groups(model, skip: list[str]) -> list[list[str]]:
    """The weight layers (MatMul/Gemm by an initialiser) outside ``skip``, grouped by the weight they
    use: a flow head's unrolled Euler steps share theirs, so the 5M flow head's 264 products are 40
    groups (and 80 attention products of two activations, which are no layer to keep fp32)."""
    producer = {out: node for node in model.graph.node for out in node.output}
    inits = {init.name for init in model.graph.initializer}
    groups: dict[str, list[str]] = {}
    for node in model.graph.node:
        if node.op_type in ("MatMul", "Gemm") and node.name not in skip:
            weight = _weight_of(node, producer, inits)
            if weight is not None:
                groups.setdefault(weight, []).append(node.name)
    return list(groups.values())


def _sensitive_nodes(path: Path, feeds: list[dict], ranges, settings, exclude: list[str], work: Path):
    """The head's layers whose int8 error is largest, measured: each weight group is kept fp32 alone,
    and those that cut the mean |int8 - fp32| of ``action_normalized`` on the calibration feeds to
    below :data:`_SENSITIVE_GAIN` of its all-int8 value are kept fp32 (at most :data:`_MAX_SENSITIVE`
    groups, the largest cuts first). Returns (node names, {"error_int8", "error_kept", "kept"})."""
    import onnx
    import onnxruntime as ort

    def error(kept: list[str]) -> float:
        out = work / "sensitivity.onnx"
        _quantize(path, out, ranges, settings, kept, work)
        session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
        return float(
            np.mean([np.abs(session.run(None, f)[1] - r).mean() for f, r in zip(feeds, ref, strict=True)])
        )

    fp32 = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    ref = [fp32.run(None, f)[1] for f in feeds]
    base = error(exclude)
    cuts = sorted((error(exclude + group), group) for group in _weight_groups(onnx.load(str(path)), exclude))
    chosen = [g for e, g in cuts if e < _SENSITIVE_GAIN * base][:_MAX_SENSITIVE]
    kept = [n for g in chosen for n in g]
    return kept, {"error_int8": base, "error_kept": error(exclude + kept), "kept": kept}


_SENSITIVE_GAIN = 0.8  # a layer is kept fp32 when that alone cuts the head's error by 20% or more
_MAX_SENSITIVE = 3


def _calibrate(model_path: Path, reader: _Feeds, work: Path):
    """MinMax ranges of every tensor feeding a quantized op (ONNX Runtime's calibrator)."""
    from onnxruntime.quantization.calibrate import CalibrationMethod, create_calibrator

    calibrator = create_calibrator(
        model_path,
        list(QUANTIZED_OPS),
        augmented_model_path=str(work / f"{model_path.stem}.augmented.onnx"),
        calibrate_method=CalibrationMethod.MinMax,
    )
    reader.rewind()
    calibrator.collect_data(reader)
    return calibrator.compute_data()


def _merge(ranges: list):
    """The union of several MinMax calibrations: the lowest low and the highest high per tensor."""
    from onnxruntime.quantization.calibrate import CalibrationMethod, TensorData, TensorsData

    merged: dict[str, Any] = {}
    for r in ranges:
        for name, data in r.items():
            lo, hi = np.asarray(data.range_value[0]), np.asarray(data.range_value[1])
            if name in merged:
                lo, hi = np.minimum(lo, merged[name][0]), np.maximum(hi, merged[name][1])
            merged[name] = (lo, hi)
    data = {name: TensorData(lowest=lo, highest=hi) for name, (lo, hi) in merged.items()}
    return TensorsData(CalibrationMethod.MinMax, data)


def _quantize(model, out: Path, ranges, settings: QuantizeSettings, exclude: list[str], work: Path) -> None:
    """``quantize_static`` of ``model`` (path or ModelProto) into ``out`` with the given ranges."""
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.calibrate import CalibrationMethod, save_tensors_data

    cache = work / f"{out.stem}.ranges.json"
    save_tensors_data(ranges, cache)
    with _without_preprocessing_advice():
        quantize_static(
            model,
            out,
            calibration_data_reader=None,  # the ranges come from the cache written above
            quant_format=QuantFormat.QDQ,
            op_types_to_quantize=list(QUANTIZED_OPS),
            per_channel=settings.per_channel,
            activation_type=getattr(QuantType, _TYPES[settings.activation_type]),
            weight_type=getattr(QuantType, _TYPES[settings.weight_type]),
            nodes_to_exclude=exclude,
            calibrate_method=CalibrationMethod.MinMax,
            calibration_cache_path=cache,
        )


class _PreprocessingAdvice(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Please consider")


@contextlib.contextmanager
def _without_preprocessing_advice():
    """``quantize_static`` logs two root-logger warnings per graph advising ONNX Runtime's
    pre-processing (shape inference and graph optimisation), 88 lines for a 20-task tabletop export. The
    exported graphs carry their shapes, and sessions optimise them on load, so the advice is dropped
    while it runs."""
    advice = _PreprocessingAdvice()
    logging.getLogger().addFilter(advice)
    try:
        yield
    finally:
        logging.getLogger().removeFilter(advice)


def _with_initializers(model, values: dict[str, np.ndarray]):
    """A copy of ``model`` with the initialisers named in ``values`` replaced."""
    from onnx import numpy_helper

    copy = type(model)()
    copy.CopyFrom(model)
    for init in copy.graph.initializer:
        if init.name in values:
            init.CopyFrom(numpy_helper.from_array(np.asarray(values[init.name]), init.name))
    return copy


def _quantize_task_graph(
    src: Path, graph: dict, dst: Path, frames: np.ndarray, tasks: np.ndarray, settings, work: Path
) -> dict[str, Any]:
    """``encode_task.onnx`` and its table, quantized per task with ranges merged over tasks (module
    docstring). frames (M, V, 3, S, S), tasks (M,). Returns the graph's quantization record."""
    import onnx
    from onnx import numpy_helper

    with np.load(src / graph["task_tables"]) as npz:
        tables = {name: npz[name] for name in npz.files}
    model = onnx.load(str(src / graph["file"]))
    n_tasks = next(iter(tables.values())).shape[0]
    per_task = []
    for t in range(n_tasks):
        path = work / f"encode_task_{t}.onnx"
        onnx.save(_with_initializers(model, {k: v[t] for k, v in tables.items()}), str(path))
        rows = np.flatnonzero(tasks == t)
        rows = rows if rows.size else np.arange(len(tasks))  # a task without demos: every frame
        reader = _Feeds([{"images": frames[rows[s]]} for s in _batches(len(rows), settings.batch)])
        per_task.append(_calibrate(path, reader, work))
    ranges = _merge(per_task)
    quantized = []
    for t in range(n_tasks):
        out = work / f"encode_task_{t}.int8.onnx"
        _quantize(work / f"encode_task_{t}.onnx", out, ranges, settings, [], work)
        quantized.append(onnx.load(str(out)))
    first = quantized[0]
    names = [init.name for init in first.graph.initializer]
    for t, q in enumerate(quantized[1:], 1):
        if [i.name for i in q.graph.initializer] != names or len(q.graph.node) != len(first.graph.node):
            raise MinervaError(
                f"task {t}'s quantized encode_task graph differs in structure from task 0's "
                "(report the onnxruntime version)"
            )
    values = [{i.name: numpy_helper.to_array(i) for i in q.graph.initializer} for q in quantized]
    varying = [n for n in names if any(not np.array_equal(v[n], values[0][n]) for v in values[1:])]
    onnx.save(first, str(dst / graph["file"]))
    np.savez(dst / graph["task_tables"], **{n: np.stack([v[n] for v in values]) for n in varying})
    return {"fp32_nodes": [], "tasks_calibrated": int(len(np.unique(tasks)))}


def _fp32_outputs(src: Path, graph: dict, feeds: list[dict[str, np.ndarray]]) -> np.ndarray:
    import onnxruntime as ort

    session = ort.InferenceSession(str(src / graph["file"]), providers=["CPUExecutionProvider"])
    return np.concatenate([session.run(None, f)[0] for f in feeds])


def quantize_export(
    src: str | Path,
    out: str | Path,
    calibration: CalibrationSet,
    settings: QuantizeSettings | None = None,
    seed: int = 0,
) -> Path:
    """Write the int8 version of the fp32 export ``src`` into ``out`` (replacing it); see the module
    docstring. ``seed``: the flow head's calibration noise. Returns ``out``."""
    from minerva_models.onnx_policy import MANIFEST

    settings = settings or QuantizeSettings()
    src, out = Path(src), Path(out)
    manifest, cfg = _fp32_manifest(src)
    calibration.check(cfg, int(manifest.get("input_size", cfg.image_size)))
    graphs = manifest["graphs"]
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".quantize-", dir=out.parent))
    work = Path(tempfile.mkdtemp(prefix="minerva-quantize-"))
    try:
        for graph in graphs.values():  # the files a graph does not replace (none today) carry over
            for key in ("file", "task_tables"):
                if key in graph:
                    shutil.copy2(src / graph[key], tmp / graph[key])
        feeds = _calibration_feeds(src, graphs, cfg, calibration, settings, seed)
        records = _quantize_graphs(src, graphs, feeds, settings, tmp, work)
        manifest["quantization"] = _quantization_record(cfg, calibration, settings, records, seed)
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
        if tmp.exists():
            shutil.rmtree(tmp)
    return out


def _fp32_manifest(src: Path) -> tuple[dict[str, Any], Any]:
    """The fp32 export's manifest and its :class:`MinervaConfig`; a one-line error for anything else."""
    from minerva_models.config import MinervaConfig
    from minerva_models.onnx_policy import MANIFEST

    try:
        manifest = json.loads((src / MANIFEST).read_text())
    except (OSError, ValueError) as exc:
        raise MinervaError(f"{str(src)!r} is not an ONNX export ({exc}; export with --format onnx)") from None
    if "quantization" in manifest:
        raise MinervaError(f"{str(src)!r} is already quantized (quantize the fp32 export)")
    return manifest, MinervaConfig.from_dict(manifest["config"])


@dataclass
class _CalibrationFeeds:
    """The calibration set as each graph takes it: ``encode`` and ``chunk`` feed batches, and the
    frames (N*T, V, 3, S, S) with their task ids (N*T,) for ``encode_task``."""

    encode: list[dict[str, np.ndarray]]
    chunk: list[dict[str, np.ndarray]]
    frames: np.ndarray
    frame_tasks: np.ndarray


def _calibration_feeds(
    src: Path, graphs: dict, cfg, calibration: CalibrationSet, settings: QuantizeSettings, seed: int
) -> _CalibrationFeeds:
    """The encoder's feeds are the calibration frames; the chunk graph's are the fp32 encoder's features
    of them, with their raw states and task ids (flow: initial noise, inpainting weight 0)."""
    n, t = len(calibration), cfg.n_obs_steps
    frames = calibration.images.reshape(n * t, *calibration.images.shape[2:])  # (N*T, V, 3, S, S)
    frame_tasks = np.repeat(calibration.task_index, t)  # (N*T,)
    encode_feeds = [
        {"images": frames[s], "task_index": frame_tasks[s]} for s in _batches(n * t, settings.batch)
    ]
    features = _fp32_outputs(src, graphs["encode"], encode_feeds)  # (N*T, V, F)
    features = features.reshape(n, t, *features.shape[1:])  # (N, T, V, F)
    chunk_feeds = []
    rng = np.random.default_rng(seed)
    for s in _batches(n, settings.batch):
        feed = {
            "features": features[s],
            "state": calibration.state[s],
            "task_index": calibration.task_index[s],
        }
        if cfg.head == "flow":
            shape = (len(feed["features"]), cfg.chunk_size, cfg.action_dim)
            feed["noise"] = (rng.standard_normal(shape) * cfg.noise_temperature).astype(np.float32)
            feed["inpaint_target"] = feed["inpaint_weight"] = np.zeros(shape, np.float32)
        chunk_feeds.append(feed)
    return _CalibrationFeeds(encode_feeds, chunk_feeds, frames, frame_tasks)


def _quantize_graphs(
    src: Path, graphs: dict, feeds: _CalibrationFeeds, settings: QuantizeSettings, dst: Path, work: Path
) -> dict[str, Any]:
    """Calibrate and quantize every graph of ``src`` into ``dst``; returns each graph's record (which
    nodes stayed fp32, and the head's measured sensitivity)."""
    import onnx

    records: dict[str, Any] = {}
    for name, graph_feeds in (("encode", feeds.encode), ("chunk", feeds.chunk)):
        path = src / graphs[name]["file"]
        exclude = []
        if name == "chunk" and settings.head_output_fp32:
            exclude = head_output_nodes(onnx.load(str(path)))
        ranges = _calibrate(path, _Feeds(graph_feeds), work)
        records[name] = {"fp32_nodes": list(exclude)}
        if name == "chunk" and settings.sensitive_fp32:
            kept, measured = _sensitive_nodes(path, graph_feeds, ranges, settings, exclude, work)
            exclude = exclude + kept
            records[name] = {"fp32_nodes": exclude, "sensitivity": measured}
        _quantize(path, dst / graphs[name]["file"], ranges, settings, exclude, work)
    if "encode_task" in graphs:
        records["encode_task"] = _quantize_task_graph(
            src, graphs["encode_task"], dst, feeds.frames, feeds.frame_tasks, settings, work
        )
    return records


def _quantization_record(
    cfg, calibration: CalibrationSet, settings: QuantizeSettings, records: dict[str, Any], seed: int
) -> dict[str, Any]:
    """The int8 manifest's ``quantization``: the calibration set, the settings and each graph's record."""
    import onnxruntime

    n = len(calibration)
    return {
        "precision": "int8",
        "format": "QDQ",
        "calibration": {
            "method": "MinMax",
            "windows": n,
            "frames": n * cfg.n_obs_steps,
            "tasks": int(len(np.unique(calibration.task_index))),
            "source": calibration.source,
            "flow_noise_seed": seed if cfg.head == "flow" else None,
        },
        "settings": settings.to_dict(),
        "quantized_ops": list(QUANTIZED_OPS),
        "fp32_ops": "every op but " + ", ".join(QUANTIZED_OPS),
        "graphs": records,
        "onnxruntime": onnxruntime.__version__,
    }
