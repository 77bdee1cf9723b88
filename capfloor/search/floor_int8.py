"""The floor's int8 closed-loop success (``capfloor search --quantize int8``), which the report shows
beside its fp32 success, size and latency.

The floor's checkpoint (:func:`~capfloor.search.entry.floor_checkpoint`) is rolled out as its int8
ONNX export (runtime ``onnx-int8``: :func:`capfloor.deploy.quantize.export_onnx_int8`, calibrated on
the demos the checkpoint trained on, as ``floor/onnx-int8`` is) on the init states its search
evaluation ran (``trials/KEY/eval.jsonl``), with the same executor seeds. That evaluation's own
success (the study's ``eval.runtime``) is the fp32 figure beside it: the same rollouts but for the
runtime, compared as counts (the search keeps no per-rollout outcomes to pair;
``benchmarks/int8_closed_loop.py`` pairs them). A search that decided on the int8 policy
(``--set eval.runtime=onnx-int8``) has its int8 success already: it is reported as is, without an fp32
one. Written to ``floor/int8_eval.json``; measured again only for another floor.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from capfloor.common.stats import wilson_interval
from capfloor.search.records import same_trial_checkpoint

__all__ = ["floor_int8_eval_of", "measure_floor_int8"]

INT8_EVAL = "int8_eval.json"


def _search_evaluation(checkpoint: Path) -> tuple[int, int, int]:
    """(init states, successes, rollouts) of the search's evaluation of ``checkpoint``'s training: its
    batches of inits ``0..stop-1`` in ``trials/KEY/eval.jsonl`` beside ``train/checkpoint``."""
    log = Path(checkpoint).parent.parent / "eval.jsonl"
    lines = log.read_text().splitlines() if log.is_file() else []
    rows = [json.loads(line) for line in lines if line.strip()]
    counts = [c for row in rows for c in row["per_suite"].values()]
    stop = max((row["inits"][1] for row in rows), default=0)
    return stop, sum(k for k, _ in counts), sum(n for _, n in counts)


def _rate(k: int, n: int) -> dict[str, Any]:
    success = k / n if n else None
    return {"successes": k, "rollouts": n, "success": success, "ci95": list(wilson_interval(k, n))}


def measure_floor_int8(
    checkpoint: Path | None, runtime: str, run_dir: Path, workers: int = 1, max_inits: int | None = None
) -> Path | None:
    """Roll the floor's ``checkpoint`` out as int8 on its search evaluation's init states (at most
    ``max_inits``) and write ``run_dir/floor/int8_eval.json``; ``runtime``: the one the search evaluated
    with. Returns the file (None without a floor checkpoint, or one the search never evaluated)."""
    from capfloor.evaluate import Evaluator

    if checkpoint is None:
        return None
    path = Path(run_dir) / "floor" / INT8_EVAL
    if floor_int8_eval_of(run_dir, checkpoint) is not None:
        return path
    stop, k, n = _search_evaluation(checkpoint)
    if stop == 0:
        return None
    extra = json.loads((Path(checkpoint) / "config.json").read_text()).get("extra") or {}
    out: dict[str, Any] = {"checkpoint": str(checkpoint), "tasks": extra.get("tasks")}
    if runtime == "onnx-int8":  # the search decided on the int8 policy: its evaluation is the int8 one
        out.update(int8={"runtime": runtime, "inits": stop, **_rate(k, n)}, fp32=None, same_inits=True)
    else:
        inits = min(stop, max_inits) if max_inits else stop
        print(f"rolling the floor out as int8 ({checkpoint}): {inits} init states per task")
        with Evaluator(checkpoint, extra["tasks"], workers, progress=False, runtime="onnx-int8") as ev:
            result = ev.run(range(inits))
        out.update(
            int8={"runtime": "onnx-int8", "inits": inits, **_rate(result.successes, result.n_rollouts)},
            fp32={"runtime": runtime, "inits": stop, **_rate(k, n)},
            same_inits=inits == stop,
            wall_s=round(result.wall_s, 1),
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1))
    return path


def floor_int8_eval_of(run_dir: Path, checkpoint: Path | None) -> dict[str, Any] | None:
    """``run_dir/floor/int8_eval.json`` if it rolled ``checkpoint`` out; None if it is missing,
    unreadable or of an earlier floor (compared by the trial's own tail, as the latency is)."""
    path = Path(run_dir) / "floor" / INT8_EVAL
    if checkpoint is None or not path.is_file():
        return None
    try:
        measured = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return measured if same_trial_checkpoint(measured.get("checkpoint"), checkpoint) else None
