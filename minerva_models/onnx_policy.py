"""An exported MINERVA policy run by ONNX Runtime, behind the interface the executors drive.

An export directory (written by ``capfloor export CKPT --format onnx``) holds its graphs and a
manifest; normalisation is inside the graphs, so a deployment needs nothing but ONNX Runtime::

    encode.onnx   images uint8 (N, V, 3, S, S) + task_index int64 (N,) -> features (N, V, F)
                  (S = manifest["input_size"], the camera's resolution; resize to
                  config.image_size, centre crop and /255 inside)
    chunk.onnx    features (B, T, V, F) + raw state (B, T, state_dim) + task_index (B,)
                  [flow: + noise (B, H, A), the initial x = temperature * eps, and
                  inpaint_target, inpaint_weight (B, H, A), RTC's pull of each Euler step's
                  clean estimate toward a target (weight 0 samples plainly)]
                  -> action (B, H, A) raw, action_normalized (B, H, A)
                  (flow: the Euler steps unrolled; l1: the one-pass head)
    encode_task.onnx  (optional) encode.onnx for one task, FiLM folded into the depthwise convs:
                  images uint8 (N, V, 3, S, S) -> features (N, V, F), for the task whose weights
                  its initialisers hold (task 0 as written)
    encode_task.npz   every task's row of those initialisers, keyed by initialiser name, (n_tasks, ...)
    manifest.json config, views, state/action names, normalisation, opset, graph files

:class:`OnnxPolicy` reads such a directory and offers what :mod:`minerva_models.executors` calls
(``encode_frames``, ``conditioning``, ``head.sample``, ``unnormalize_action``, ``config``, ``device``),
so the same strategies and the same incremental encoding drive it. Where the export has
``encode_task.onnx``, each task in a batch is encoded by its own session of that graph, built on the
task's first use with the task's row of ``encode_task.npz`` swapped in: with no FiLM broadcast left
between the convs, ONNX Runtime keeps each residual block in its blocked (NCHWc) conv layout, and the
per-block FiLM projections, multiplies and layout reorders of ``encode.onnx`` are gone::

    policy = OnnxPolicy("export/onnx", threads=2)
    ex = make_executor("temporal_ensembling", policy, seed=0)
    ex.reset(task_index); action = ex.act(obs)

The executors treat the conditioning vector as an opaque ``(B, C)`` tensor (BID repeats it per
candidate), so here it packs the chunk graph's inputs: flattened features, raw state and the task id.
Flow noise is drawn with torch from the executor's generator exactly as :class:`FlowHead` draws it,
so a seeded rollout sees the same noise under both runtimes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from minerva_models.config import MinervaConfig
from minerva_models.errors import MinervaError
from minerva_models.policy import ACTION

__all__ = ["OnnxPolicy", "MANIFEST", "MANIFEST_VERSION", "session_options"]

MANIFEST = "manifest.json"
MANIFEST_VERSION = 1


def session_options(threads: int = 1, spinning: bool | None = None):
    """ONNX Runtime options for a control loop: ``threads`` intra-op threads, one inter-op thread,
    every graph optimisation. ``spinning`` (None: as ``OMP_WAIT_POLICY`` says, which
    :func:`capfloor.deploy.bench.tune_process` sets by machine load) keeps idle workers busy-waiting between
    the many small ops of a step; on a shared CPU they should sleep instead."""
    import onnxruntime as ort

    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise MinervaError(f"ONNX Runtime threads={threads!r} must be an integer >= 1")
    if spinning is None:
        spinning = os.environ.get("OMP_WAIT_POLICY", "").upper() != "PASSIVE"
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    opts.log_severity_level = 3  # warnings about unused initialisers are noise to a user
    return opts


class _OnnxHead:
    """``head.sample`` for the executors: unpacks the conditioning and runs the chunk graph."""

    def __init__(self, policy: OnnxPolicy):
        self._policy = policy

    def sample(
        self,
        cond: torch.Tensor,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
        inpaint: Any = None,
    ) -> torch.Tensor:
        """Packed cond (B, C) -> normalised chunk (B, H, A), as :meth:`FlowHead.sample` returns."""
        return self._policy._run_chunk(cond, generator, temperature, inpaint)[1]


class OnnxPolicy:
    """A policy exported to ONNX, run on the CPU by ONNX Runtime (see the module docstring).

    Args:
        directory: an export directory with ``manifest.json``.
        threads: ONNX Runtime intra-op threads of the encoder's sessions. The chunk graph runs on the
            calling thread alone: an intra-op pool of its own would spin against the encoder's on the
            same cores (measured here, 0.54M L1 at 2 threads: 1.4-1.8 ms per control step with the
            chunk graph on one thread, 2.0-3.7 ms with both graphs on two).
        spinning: busy-wait between ops (None: from ``OMP_WAIT_POLICY``; see :func:`session_options`).
        use_task_graph: encode with ``encode_task.onnx`` where the export has it (see
            :meth:`_task_session`); False runs the task-generic ``encode.onnx`` only.
    """

    MAX_TASK_SESSIONS = 64  # one session holds ~1.5 MB of packed 0.54M weights; LIBERO-90 has 90 tasks

    training = False

    def __init__(
        self,
        directory: str | Path,
        threads: int = 1,
        spinning: bool | None = None,
        use_task_graph: bool = True,
    ):
        import onnxruntime as ort

        path = Path(directory)
        if not (path / MANIFEST).is_file():
            raise MinervaError(
                f"{str(path)!r} has no {MANIFEST} (pass a directory written by capfloor export --format onnx)"
            )
        try:
            manifest = json.loads((path / MANIFEST).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise MinervaError(f"{str(path / MANIFEST)!r} is not valid JSON: {exc} (export again)") from None
        version = manifest.get("manifest_version") if isinstance(manifest, dict) else None
        if version != MANIFEST_VERSION:
            raise MinervaError(
                f"ONNX export {str(path)!r} has manifest_version={version!r}, this minerva_models reads "
                f"{MANIFEST_VERSION} (export the checkpoint again)"
            )
        self.path = path
        self.manifest = manifest
        self.config = MinervaConfig.from_dict(manifest["config"])
        self.input_size = int(manifest.get("input_size", self.config.image_size))  # frames the encoder takes
        self.threads = threads
        for graph in manifest["graphs"].values():
            if not (path / graph["file"]).is_file():
                raise MinervaError(f"ONNX export {str(path)!r} has no {graph['file']} (export again)")
        self._opts = session_options(threads, spinning)  # the encoders'

        def session(name: str, opts):
            file = str(path / manifest["graphs"][name]["file"])
            return ort.InferenceSession(file, sess_options=opts, providers=["CPUExecutionProvider"])

        self._sessions = {"chunk": session("chunk", session_options(1, spinning))}
        self._task_model = None
        self._task_sessions: dict[int, Any] = {}
        if "encode_task" in manifest["graphs"] and use_task_graph:  # sessions per task, on first use
            self._load_task_graph(manifest["graphs"]["encode_task"])
        else:
            self._sessions["encode"] = session("encode", self._opts)
        norm = manifest["normalization"]
        self._action_min = torch.tensor(norm[ACTION]["min"], dtype=torch.float32)
        self._action_max = torch.tensor(norm[ACTION]["max"], dtype=torch.float32)
        self._action_span = (self._action_max - self._action_min).clamp_min(1e-6)
        self.head = _OnnxHead(self)

    @property
    def device(self) -> torch.device:
        return torch.device("cpu")

    def eval(self) -> OnnxPolicy:
        return self

    def to(self, device: str | torch.device) -> OnnxPolicy:
        if torch.device(device).type != "cpu":
            raise MinervaError(f"the ONNX runtime runs on the CPU, not {device} (use --runtime torch)")
        return self

    def get_normalization(self) -> dict[str, dict[str, list[float]]]:
        return self.manifest["normalization"]

    def unnormalize_action(self, action: torch.Tensor) -> torch.Tensor:
        """Normalised [-1, 1] actions -> raw (as :meth:`MinervaPolicy.unnormalize_action` computes it)."""
        return (action.float() + 1.0) * 0.5 * self._action_span + self._action_min

    def encode_frames(
        self, images: torch.Tensor, task_index: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """uint8 frames ``(B, T, V, 3, S, S)`` -> features ``(B, T, V, F)``; the graph sees B*T frames."""
        cfg = self.config
        images = torch.as_tensor(images)
        s = self.input_size
        if images.ndim != 6 or tuple(images.shape[2:]) != (cfg.n_views, 3, s, s):
            raise MinervaError(
                f"images have shape {tuple(images.shape)}, the ONNX encoder takes (B, T, {cfg.n_views}, 3, "
                f"{s}, {s}) uint8 (render at the export's input_size, views in the order {list(cfg.views)})"
            )
        b, t = images.shape[:2]
        task = self._task_array(task_index, b)
        task = task if t == 1 else np.repeat(task, t)  # (B*T,)
        frames = np.ascontiguousarray(images.to(torch.uint8).reshape(b * t, *images.shape[2:]).numpy())
        if self._task_model is None:
            (feats,) = self._sessions["encode"].run(None, {"images": frames, "task_index": task})
        elif task.size and (task == task[0]).all():  # one task (a control loop): one run, no scatter
            (feats,) = self._task_session(int(task[0])).run(None, {"images": frames})
        else:  # one run per task in the batch
            feats = np.empty((b * t, cfg.n_views, cfg.view_feature_dim), np.float32)
            for u in np.unique(task):
                rows = task == u
                (feats[rows],) = self._task_session(int(u)).run(None, {"images": frames[rows]})
        return torch.from_numpy(feats).reshape(b, t, *feats.shape[1:])

    def _load_task_graph(self, graph: dict[str, Any]) -> None:
        import onnx

        tables_file = self.path / graph.get("task_tables", "")
        if not tables_file.is_file():
            raise MinervaError(f"ONNX export {str(self.path)!r} has no {tables_file.name} (export again)")
        with np.load(tables_file) as tables:
            self._task_tables = {name: tables[name] for name in tables.files}
        self._task_model = onnx.load(str(self.path / graph["file"]))
        inits = {init.name: init for init in self._task_model.graph.initializer}
        n_tasks = self.config.n_tasks
        bad = [n for n, table in self._task_tables.items() if n not in inits or table.shape[0] != n_tasks]
        if bad:
            raise MinervaError(
                f"ONNX export {str(self.path)!r}: {graph['file']} and its table disagree on {bad[:3]} "
                "(export again)"
            )
        self._task_inits = {name: inits[name] for name in self._task_tables}

    def _task_session(self, task: int):
        """The session of ``encode_task.onnx`` with ``task``'s folded FiLM weights as its constants.

        Built on the task's first use (~0.1-0.3 s, once per task and process): the weights must be
        initialisers, not inputs, for ONNX Runtime to pack them into its blocked conv layout."""
        import onnxruntime as ort
        from onnx import numpy_helper

        session = self._task_sessions.pop(task, None)
        if session is None:
            for name, init in self._task_inits.items():
                init.CopyFrom(numpy_helper.from_array(self._task_tables[name][task], name))
            model = self._task_model.SerializeToString()
            session = ort.InferenceSession(model, sess_options=self._opts, providers=["CPUExecutionProvider"])
            if len(self._task_sessions) >= self.MAX_TASK_SESSIONS:
                self._task_sessions.pop(next(iter(self._task_sessions)))  # the least recently used
        self._task_sessions[task] = session  # re-inserted: most recently used last
        return session

    def conditioning(
        self, features: torch.Tensor, state: torch.Tensor, task_index: torch.Tensor
    ) -> torch.Tensor:
        """features (B, T, V, F) + raw state (B, T, sd) + task (B,) -> packed (B, T*V*F + T*sd + 1)."""
        cfg = self.config
        b, t = features.shape[:2]
        if t != cfg.n_obs_steps or state.shape[1] != cfg.n_obs_steps:
            raise MinervaError(
                f"got {t} feature steps and {state.shape[1]} state steps, config.n_obs_steps="
                f"{cfg.n_obs_steps} (pass exactly n_obs_steps observation steps)"
            )
        task = self._task_array(task_index, b).astype(np.float32)[:, None]  # exact below 2**24
        # packed with numpy (a copy of each part, as torch.cat makes, at a fraction of its call cost)
        parts = [np.asarray(x.detach().float().cpu()).reshape(b, -1) for x in (features, state)]
        return torch.from_numpy(np.concatenate([*parts, task], axis=1))

    def predict_chunk_from_features(
        self,
        features: torch.Tensor,
        state: torch.Tensor,
        task_index: torch.Tensor,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """Cached features (B, T, V, F) + raw state (B, T, sd) -> raw action chunk (B, H, action_dim)."""
        state = torch.as_tensor(state, dtype=torch.float32)
        return self._run_chunk(self.conditioning(features, state, task_index), generator, temperature)[0]

    def predict_chunk(
        self,
        images: torch.Tensor,
        state: torch.Tensor,
        task_index: torch.Tensor,
        generator: torch.Generator | None = None,
        temperature: float | None = None,
    ) -> torch.Tensor:
        """uint8 frames (B, T, V, 3, S, S) + raw state (B, T, sd) + task (B,) -> raw chunk (B, H, A)."""
        features = self.encode_frames(images, task_index)
        return self.predict_chunk_from_features(features, state, task_index, generator, temperature)

    def _run_chunk(
        self,
        cond: torch.Tensor,
        generator: torch.Generator | None,
        temperature: float | None,
        inpaint: Any = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Packed cond (B, C) -> (raw chunk, normalised chunk), each (B, H, A)."""
        cfg = self.config
        b = cond.shape[0]
        n_feat = cfg.n_obs_steps * cfg.n_views * cfg.view_feature_dim
        n_state = cfg.n_obs_steps * cfg.state_dim
        packed = cond.float().numpy()  # unpacked with numpy: a few microseconds against torch's tens
        feeds = {
            "features": np.ascontiguousarray(
                packed[:, :n_feat].reshape(b, cfg.n_obs_steps, cfg.n_views, cfg.view_feature_dim)
            ),
            "state": np.ascontiguousarray(
                packed[:, n_feat : n_feat + n_state].reshape(b, cfg.n_obs_steps, cfg.state_dim)
            ),
            "task_index": np.rint(packed[:, -1]).astype(np.int64),
        }
        if cfg.head == "flow":
            temp = cfg.noise_temperature if temperature is None else float(temperature)
            shape = (b, cfg.chunk_size, cfg.action_dim)
            noise_device = generator.device if generator is not None else torch.device("cpu")
            # the same draw as FlowHead.sample, so seeded rollouts match the torch runtime
            x0 = torch.randn(shape, generator=generator, device=noise_device).float().cpu() * temp
            feeds["noise"] = x0.numpy()
            if inpaint is None:  # weight 0: no pull toward any target
                feeds["inpaint_target"] = feeds["inpaint_weight"] = np.zeros(shape, np.float32)
            else:
                target, weight = getattr(inpaint, "target", None), getattr(inpaint, "weight", None)
                if target is None or weight is None:
                    raise MinervaError(
                        "the ONNX runtime inpaints only toward a target (pass a "
                        "minerva_models.executors.SoftInpaint, as the rtc executor does)"
                    )
                feeds["inpaint_target"] = target.float().expand(shape).contiguous().numpy()
                feeds["inpaint_weight"] = weight.float().expand(shape).contiguous().numpy()
        raw, normalized = self._sessions["chunk"].run(None, feeds)
        return torch.from_numpy(raw), torch.from_numpy(normalized)

    def _task_array(self, task_index: Any, b: int) -> np.ndarray:
        if isinstance(task_index, torch.Tensor) and task_index.dtype == torch.long and not task_index.is_cuda:
            task = task_index.numpy().reshape(-1)  # shares its memory: nothing here writes to it
        else:
            task = np.asarray(torch.as_tensor(task_index, dtype=torch.long).cpu(), dtype=np.int64).reshape(-1)
        if task.size == 1 and b > 1:
            task = np.repeat(task, b)
        if task.size != b or (task.size and (task.min() < 0 or task.max() >= self.config.n_tasks)):
            raise MinervaError(
                f"task index {task.tolist()} does not give one id in 0..{self.config.n_tasks - 1} per sample "
                f"(config.n_tasks={self.config.n_tasks})"
            )
        return task
