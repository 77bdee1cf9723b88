"""``capfloor export``: turn a checkpoint into a deployable artefact, one function per format.

    export("runs/t0/checkpoint", "onnx", "deploy/")   # -> the directory written

Formats live in the registry :data:`EXPORT_FORMATS` (name -> ``fn(checkpoint_dir, out_dir) -> Path``);
another module adds its own with :func:`register_export_format`.

``onnx`` writes the graphs and the manifest that :class:`minerva_models.onnx_policy.OnnxPolicy`
runs (see that module for their inputs and outputs). The graphs are traced from the policy's own
methods in eval mode (``encode_frames``, ``conditioning``, ``head.sample``, ``unnormalize_action``),
so they compute what the PyTorch runtime computes; torch's dynamo exporter unrolls the flow head's
Euler loop, and ONNX Runtime folds the BatchNorms into the convolutions itself.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from capfloor.common.errors import CapfloorError
from capfloor.common.registry import Registry

__all__ = [
    "EXPORT_FORMATS",
    "ONNX_OPSET",
    "export",
    "export_onnx",
    "export_onnx_policy",
    "onnx_export_is_current",
    "register_export_format",
    "weights_digest",
]

ONNX_OPSET = 18  # the dynamo exporter's own opset in torch 2.10; ONNX Runtime >= 1.14 runs it

ExportFn = Callable[[Path, Path], Path]
EXPORT_FORMATS: Registry[ExportFn] = Registry("export format")


def register_export_format(name: str, fn: ExportFn) -> None:
    """Make ``capfloor export --format name`` call ``fn(checkpoint_dir, out_dir) -> written dir``."""
    EXPORT_FORMATS.register(name, fn)


def export(checkpoint: str | Path, fmt: str, out: str | Path) -> Path:
    """Export ``checkpoint`` in format ``fmt`` into ``out``; returns the directory written."""
    fn = EXPORT_FORMATS.get(fmt)
    path = Path(checkpoint)
    if not path.is_dir():
        raise CapfloorError(
            f"checkpoint {str(path)!r} is not a directory (pass a checkpoint dir written by `capfloor train`)"
        )
    return fn(path, Path(out))


def _feature_names(extra: dict[str, Any], key: str, dim: int, prefix: str) -> list[str]:
    """Names of ``key``'s dimensions from the training dataset's lerobot metadata, else ``prefix_i``."""
    dataset = extra.get("dataset")
    try:
        info = json.loads((Path(dataset) / "meta" / "info.json").read_text()) if dataset else {}
        names = info["features"][key]["names"]
    except (OSError, ValueError, KeyError, TypeError):
        names = None
    if isinstance(names, dict):  # lerobot also writes {"motors": [...]}
        names = next(iter(names.values()), None)
    if isinstance(names, list) and len(names) == dim and all(isinstance(n, str) for n in names):
        return names
    return [f"{prefix}_{i}" for i in range(dim)]


def _graphs(policy):
    """The modules that become ``encode.onnx``, ``chunk.onnx`` and (flow) ``chunk_inpaint.onnx``."""
    import torch
    from torch import nn

    from minerva_models.executors import SoftInpaint

    class EncodeNewestFrame(nn.Module):
        """images uint8 (N, V, 3, S, S) + task (N,) -> features (N, V, F)."""

        def __init__(self):
            super().__init__()
            self.policy = policy

        def forward(self, images: torch.Tensor, task_index: torch.Tensor) -> torch.Tensor:
            return self.policy.encode_frames(images[:, None], task_index)[:, 0]

    class ChunkFromFeatures(nn.Module):
        """features (B, T, V, F), raw state (B, T, sd), task (B,) [, x0, inpainting] -> raw, normalised."""

        def __init__(self):
            super().__init__()
            self.policy = policy

        def forward(
            self,
            features: torch.Tensor,
            state: torch.Tensor,
            task_index: torch.Tensor,
            noise: torch.Tensor | None = None,
            inpaint_target: torch.Tensor | None = None,
            inpaint_weight: torch.Tensor | None = None,
        ) -> tuple[torch.Tensor, torch.Tensor]:
            cond = self.policy.conditioning(features, state, task_index)
            inpaint = None if inpaint_target is None else SoftInpaint(inpaint_target, inpaint_weight)
            # noise is the initial x (temperature applied by the caller), hence temperature 1
            normalized = self.policy.head.sample(cond, temperature=1.0, noise=noise, inpaint=inpaint)
            return self.policy.unnormalize_action(normalized), normalized

    return EncodeNewestFrame().eval(), ChunkFromFeatures().eval()


def _task_graph(policy):
    """The module that becomes ``encode_task.onnx``: the newest frame's encoding for one task, with
    that task's FiLM folded into the depthwise convs (``VisionEncoder.fold_film``), and the table of
    every task's folded weights under the graph's initialiser names.

    The folded weights are traced as graph inputs (so that no exporter pass folds or merges them:
    an untrained policy's zero biases are all equal) and become task 0's initialisers after export
    (:func:`_inputs_to_initializers`); a runtime swaps in another task's row of the table at episode
    start (:meth:`OnnxPolicy._task_session`). Returns (module, {name: (n_tasks, ...) float32 array})."""
    import numpy as np
    import torch
    from torch import nn

    from minerva_models.encoder import preprocess_images

    encoder, cfg = policy.encoder, policy.config
    with torch.no_grad():
        rows = [encoder.fold_film(policy.task_embed.weight[t]) for t in range(cfg.n_tasks)]
    tables = {name: np.stack([row[name].numpy() for row in rows]).astype(np.float32) for name in rows[0]}
    names = list(tables)

    class EncodeNewestFrameForTask(nn.Module):
        """images uint8 (N, V, 3, S, S) + the folded weights, a list in ``names`` order -> (N, V, F)."""

        def __init__(self):
            super().__init__()
            self.policy = policy

        def forward(self, images: torch.Tensor, folded: list[torch.Tensor]) -> torch.Tensor:
            crops = preprocess_images(images[:, None], cfg.image_size, cfg.crop_size, False, None)[:, 0]
            return encoder.forward_folded(crops, dict(zip(names, folded, strict=True)))

    return EncodeNewestFrameForTask().eval(), tables


def _inputs_to_initializers(path: Path, values: dict[str, Any]) -> None:
    """Turn the graph inputs named in ``values`` into initialisers holding those values: constants to
    ONNX Runtime, which packs them into its conv layouts, and names a runtime can swap."""
    import numpy as np
    import onnx
    from onnx import numpy_helper

    model = onnx.load(str(path))
    graph = model.graph
    kept = [i for i in graph.input if i.name not in values]
    if len(kept) != len(graph.input) - len(values):
        raise CapfloorError(f"ONNX export of {path.name} lost some task weights (report the torch version)")
    del graph.input[:]
    graph.input.extend(kept)
    graph.initializer.extend(numpy_helper.from_array(np.asarray(v), name) for name, v in values.items())
    onnx.save(model, str(path))


def _export_graph(
    module, args: tuple, graph: dict[str, Any], directory: Path, dynamic_shapes: Any = None
) -> None:
    """Trace ``module`` with torch's dynamo exporter into ``directory / graph["file"]``; by default
    every input's first axis is the batch (dynamic), else as ``dynamic_shapes`` says (torch.export's
    form, by argument name)."""
    import torch

    dim = torch.export.Dim("batch", min=1, max=4096)
    # The exporter logs a warning per unannotated custom-op parameter through torch's "torch.onnx"
    # logger: with torchvision imported (lerobot imports it), 4 lines for roi_align/roi_pool per graph,
    # a dozen in a search's report. Raised to errors for the export, then put back.
    onnx_log = logging.getLogger("torch.onnx")
    level = onnx_log.level
    onnx_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's deprecation and axis-naming chatter
            program = torch.onnx.export(
                module,
                args,
                input_names=graph["inputs"],
                output_names=graph["outputs"],
                dynamic_shapes=dynamic_shapes or {name: {0: dim} for name in graph["inputs"]},
                opset_version=ONNX_OPSET,
                dynamo=True,
                external_data=False,
                verbose=False,
            )
    except Exception as exc:  # noqa: BLE001 - the exporter raises many types; one line for the user
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CapfloorError(
            f"ONNX export of {graph['file']} failed: {first} (rerun with --debug for the trace)"
        ) from exc
    finally:
        onnx_log.setLevel(level)
    program.save(str(directory / graph["file"]))


def export_onnx_policy(
    policy,
    out: str | Path,
    task_map: dict[int, str] | None = None,
    extra: dict[str, Any] | None = None,
    weights_sha256: str | None = None,
    input_size: int | None = None,
    task_graph: bool = True,
) -> Path:
    """Write ``policy``'s ONNX graphs and ``manifest.json`` into ``out`` (replacing an earlier export).

    ``weights_sha256``: the digest of the checkpoint file the policy came from (:func:`weights_digest`),
    recorded so that :func:`onnx_export_is_current` can tell a stale export from a current one.
    ``input_size``: the frame size the encode graph takes (default: the training data's camera
    resolution, ``extra["data_resolution"]``, else ``config.image_size``); frames at another size than
    ``image_size`` are resized inside the graph, as :func:`preprocess_images` resizes them.
    ``task_graph``: also write ``encode_task.onnx`` and its table (see :func:`_task_graph`), the
    faster encoder that :class:`OnnxPolicy` runs when a batch holds one task (1.4x at one thread on
    the 0.54M; ``benchmarks/latency.py``)."""
    from minerva_models.onnx_policy import MANIFEST

    extra = dict(extra or {})
    cfg = policy.config
    size = int(input_size or extra.get("data_resolution") or cfg.image_size)
    policy = policy.to("cpu").eval()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=out.parent))
    try:
        encode, chunk = _graphs(policy)
        images, task, chunk_in, chunk_args = _trace_inputs(cfg, size)
        graphs = {
            "encode": {"file": "encode.onnx", "inputs": ["images", "task_index"], "outputs": ["features"]},
            "chunk": {"file": "chunk.onnx", "inputs": chunk_in, "outputs": ["action", "action_normalized"]},
        }
        _export_graph(encode, (images, task), graphs["encode"], tmp)
        _export_graph(chunk, chunk_args, graphs["chunk"], tmp)
        if task_graph:
            graphs["encode_task"] = _export_task_graph(policy, images, tmp)
        manifest = _manifest(policy, size, graphs, task_map, extra, weights_sha256)
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out


def _trace_inputs(cfg, size: int) -> tuple[Any, Any, list[str], tuple]:
    """Example inputs to trace with (batch 2; the batch axis is dynamic): uint8 frames (2, V, 3, S, S),
    task ids (2,), and the chunk graph's input names and arguments (flow: with RTC's inpainting, which
    is part of the one flow graph; weight 0 is plain sampling)."""
    import torch

    b = 2
    t, v, f = cfg.n_obs_steps, cfg.n_views, cfg.view_feature_dim
    images = torch.randint(0, 256, (b, v, 3, size, size), dtype=torch.uint8)
    task = torch.zeros(b, dtype=torch.long)
    feats = torch.randn(b, t, v, f)
    state = torch.randn(b, t, cfg.state_dim)
    x0 = torch.randn(b, cfg.chunk_size, cfg.action_dim)
    chunk_in = ["features", "state", "task_index"]
    chunk_args: tuple = (feats, state, task)
    if cfg.head == "flow":
        chunk_in += ["noise", "inpaint_target", "inpaint_weight"]
        chunk_args += (x0, x0.clone(), torch.rand_like(x0))
    return images, task, chunk_in, chunk_args


def _export_task_graph(policy, images, directory: Path) -> dict[str, Any]:
    """Write ``encode_task.onnx`` (task 0's folded weights as initialisers) and every task's table
    ``encode_task.npz`` into ``directory`` (see :func:`_task_graph`); returns the manifest's entry."""
    import numpy as np
    import torch

    folded, tables = _task_graph(policy)
    entry = {
        "file": "encode_task.onnx",
        "inputs": ["images"],
        "outputs": ["features"],
        "task_tables": "encode_task.npz",
    }
    task0 = {name: table[0] for name, table in tables.items()}
    graph = {**entry, "inputs": ["images", *tables]}
    weights = [torch.from_numpy(v) for v in task0.values()]
    # forward(images, folded): the batch axis of the images only; the weights' shapes are fixed
    batch = torch.export.Dim("batch", min=1, max=4096)
    shapes = {"images": {0: batch}, "folded": [None] * len(weights)}
    _export_graph(folded, (images, weights), graph, directory, dynamic_shapes=shapes)
    _inputs_to_initializers(directory / graph["file"], task0)
    np.savez(directory / entry["task_tables"], **tables)
    return entry


def _manifest(
    policy,
    size: int,
    graphs: dict[str, Any],
    task_map: dict[int, str] | None,
    extra: dict[str, Any],
    weights_sha256: str | None,
) -> dict[str, Any]:
    """``manifest.json``: what :class:`OnnxPolicy` needs to run the graphs, and where they came from."""
    import torch

    from minerva_models.onnx_policy import MANIFEST_VERSION
    from minerva_models.policy import ACTION, OBS_STATE

    cfg = policy.config
    return {
        "format": "minerva-onnx",
        "manifest_version": MANIFEST_VERSION,
        "opset": ONNX_OPSET,
        "config": cfg.to_dict(),
        "views": list(cfg.views),
        "image_size": cfg.image_size,
        "input_size": size,
        "state_names": _feature_names(extra, OBS_STATE, cfg.state_dim, "state"),
        "action_names": _feature_names(extra, ACTION, cfg.action_dim, "action"),
        "normalization": policy.get_normalization(),
        "tasks": {str(int(k)): str(val) for k, val in (task_map or {}).items()},
        "graphs": graphs,
        "checkpoint_extra": extra,
        "weights_sha256": weights_sha256,
        "torch": torch.__version__,
    }


def weights_digest(checkpoint: Path) -> str:
    """sha256 of a checkpoint's weights file: the manifest records which weights its graphs hold."""
    import hashlib

    return hashlib.sha256((Path(checkpoint) / "model.safetensors").read_bytes()).hexdigest()


def onnx_export_is_current(checkpoint: Path, out: Path) -> bool:
    """Whether ``out`` already holds an ONNX export of exactly these checkpoint weights."""
    from minerva_models.onnx_policy import MANIFEST, MANIFEST_VERSION

    try:
        manifest = json.loads((Path(out) / MANIFEST).read_text())
        return (
            manifest.get("manifest_version") == MANIFEST_VERSION
            and manifest.get("weights_sha256") == weights_digest(checkpoint)
            and all((Path(out) / g["file"]).is_file() for g in manifest["graphs"].values())
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False


def export_onnx(checkpoint: Path, out: Path) -> Path:
    """The ``onnx`` format: load ``checkpoint`` (a one-line error on a bad one) and export it."""
    from minerva_models import load_checkpoint

    policy, info = load_checkpoint(checkpoint)
    return export_onnx_policy(
        policy, out, task_map=info.task_map, extra=info.extra, weights_sha256=weights_digest(checkpoint)
    )


register_export_format("onnx", export_onnx)
# lerobot's import costs seconds: its format module loads on use.
register_export_format("lerobot", lambda ckpt, out: _export_lerobot(ckpt, out))


def _export_lerobot(checkpoint: Path, out: Path) -> Path:
    from capfloor.deploy.lerobot import export_lerobot

    return export_lerobot(checkpoint, out)
