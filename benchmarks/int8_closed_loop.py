"""The closed-loop cost of int8: one checkpoint rolled out as fp32 ONNX and as int8 ONNX on the same
init states, paired rollout by rollout; prints one JSON object.

    python benchmarks/int8_closed_loop.py runs/t0/checkpoint --tasks tabletop --workers 1
    python benchmarks/int8_closed_loop.py CKPT --calib-demos data/tabletop --out int8_cl.json

Both runtimes go through the project's evaluator as ``capfloor eval --runtime onnx`` and ``--runtime
onnx-int8`` do (:class:`capfloor.evaluate.Evaluator`): every task of the task set, init states
``0..episodes-1`` (50: all of them), the same execution strategy and the same per-episode executor
seeds. The int8 export is calibrated on the checkpoint's own training demos
(:func:`capfloor.deploy.quantize.export_onnx_int8`); ``--calib-demos DIR`` names them where the path the
checkpoint recorded is not on this machine (the checkpoint is then read through a temporary view whose
``config.json`` records DIR; the weights are the same files).

Statistics, per (task, init) pair: ``a`` both succeed, ``b`` only int8, ``c`` only fp32, ``d``
neither (n = a + b + c + d).

- Each runtime's success with its Wilson 95% interval (:func:`capfloor.common.stats.wilson_interval`,
  scipy's ``binomtest(...).proportion_ci("wilson")``), as ``capfloor eval`` prints it.
- The paired difference int8 - fp32 = (b - c) / n with Newcombe's hybrid score interval for paired
  proportions (Newcombe 1998, Stat. Med. 17:873, method 10): the Wilson intervals of the two marginal
  rates combined through the phi correlation of the pairs. The Wald interval of the paired difference
  (``capfloor.common.stats.paired_comparison``, also given) is the one McNemar's test inverts, but
  with few discordant pairs, which is what two near-identical policies give (tens in 1,000), its
  coverage falls below 95% and it collapses to zero width at b = c = 0; Newcombe's interval keeps
  near-nominal coverage there (Newcombe 1998; Fagerland, Lydersen and Laake 2013, BMC Med. Res.
  Methodol. 13:91, recommend it for this case). scipy has no paired-difference interval, so it is
  written out here from scipy's Wilson intervals.
- McNemar's exact test: two-sided ``scipy.stats.binomtest(b, b + c, 0.5)`` on the discordant pairs
  (:func:`capfloor.common.stats.mcnemar_p`).
- Per task: each runtime's rate and the task's discordant counts.

``fp32_rounding_reference``: what two fp32 runtimes alone flip, for scale. ``benchmarks/onnx_rollouts.py``
measured it (docs/results.md, 2026-12-23, a 0.54M L1 at 1,500 steps): ONNX Runtime ended 13 of 1,000
rollouts differently from PyTorch, and PyTorch with unfolded BatchNorms 9. ``--with-torch`` measures it
on this checkpoint instead: one more evaluation, PyTorch against the fp32 ONNX rollouts.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROUNDING_REFERENCE = {
    "source": "benchmarks/onnx_rollouts.py, docs/results.md (2026-12-23)",
    "checkpoint": "0.54M L1, 1,500 steps of batch 32, lr 1e-3 (the quick study's recipe)",
    "rollouts": 1000,
    "onnx_vs_torch_differing": 13,
    "torch_unfolded_vs_torch_differing": 9,
}


def newcombe_paired_interval(a: int, b: int, c: int, d: int, confidence: float = 0.95) -> tuple[float, float]:
    """Newcombe's (1998, method 10) interval of p1 - p2 = (b - c) / n for paired binary outcomes, where
    p1 = (a + b) / n and p2 = (a + c) / n: the Wilson intervals (l1, u1), (l2, u2) of the marginal rates
    combined as ``D - sqrt((p1-l1)^2 - 2 phi (p1-l1)(u2-p2) + (u2-p2)^2)`` below and the mirror above.
    phi is the pairs' correlation with Newcombe's continuity correction of a positive one
    (``max(ad - bc - n/2, 0)`` in its numerator), 0 where a margin is empty."""
    from capfloor.common.stats import wilson_interval

    n = a + b + c + d
    if n == 0:
        return -1.0, 1.0
    p1, p2 = (a + b) / n, (a + c) / n
    (l1, u1), (l2, u2) = wilson_interval(a + b, n, confidence), wilson_interval(a + c, n, confidence)
    margins = (a + b) * (c + d) * (a + c) * (b + d)
    cross = a * d - b * c
    cross = max(cross - n / 2, 0.0) if cross > 0 else cross
    phi = cross / math.sqrt(margins) if margins else 0.0
    below = math.sqrt(max((p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2, 0.0))
    above = math.sqrt(max((u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2, 0.0))
    diff = p1 - p2
    return max(-1.0, diff - below), min(1.0, diff + above)


def checkpoint_for_calibration(checkpoint: Path, demos: Path | None, tmp: Path) -> Path:
    """``checkpoint`` itself when its recorded training dataset is here (or no ``demos`` is given),
    else a view of it in ``tmp`` (its files linked, ``config.json`` recording ``demos``)."""
    config = json.loads((checkpoint / "config.json").read_text())
    recorded = (config.get("extra") or {}).get("dataset")
    if demos is None or (recorded and Path(recorded).is_dir()):
        return checkpoint
    view = tmp / "checkpoint"
    view.mkdir()
    for path in checkpoint.iterdir():
        if path.name != "config.json":
            (view / path.name).symlink_to(path.resolve())
    config["extra"] = {**(config.get("extra") or {}), "dataset": str(Path(demos).resolve())}
    (view / "config.json").write_text(json.dumps(config, indent=1))
    return view


def _rollouts(checkpoint: Path, args, runtime: str) -> tuple[dict[tuple[int, int], bool], dict, float]:
    """{(task_id, init): success}, {task_id: name} and the wall seconds of one runtime's evaluation."""
    from capfloor.evaluate import Evaluator

    start = time.perf_counter()

    def report(done: int, total: int, successes: int) -> None:  # a line in the log every 50 rollouts
        if done % 50 == 0 or done == total:
            elapsed = time.perf_counter() - start
            print(
                f"{runtime}: {done}/{total} rollouts, {successes} successes, {elapsed:.0f} s", file=sys.stderr
            )

    with Evaluator(
        checkpoint, args.tasks, args.workers, args.strategy, progress=False, runtime=runtime
    ) as ev:
        result = ev.run(range(args.episodes), on_rollout=report)
    outcomes = {(e.task_id, e.init_index): bool(e.success) for e in result.episodes}
    return outcomes, result.task_names, round(time.perf_counter() - start, 1)


def _rate(outcomes: dict[tuple[int, int], bool]) -> dict:
    from capfloor.common.stats import wilson_interval

    k, n = sum(outcomes.values()), len(outcomes)
    return {"successes": k, "n": n, "success": k / n if n else 0.0, "ci95": list(wilson_interval(k, n))}


def paired_summary(fp32: dict[tuple[int, int], bool], int8: dict[tuple[int, int], bool], names: dict) -> dict:
    """The paired comparison of int8 against fp32 over the rollouts both ran (module docstring)."""
    from capfloor.common.stats import paired_comparison

    keys = sorted(fp32.keys() & int8.keys())
    x, y = [int8[k] for k in keys], [fp32[k] for k in keys]
    a = sum(i and f for i, f in zip(x, y, strict=True))
    b = sum(i and not f for i, f in zip(x, y, strict=True))
    c = sum(f and not i for i, f in zip(x, y, strict=True))
    wald = paired_comparison(x, y)
    per_task = {}
    for task in sorted({t for t, _ in keys}):
        ks = [k for k in keys if k[0] == task]
        per_task[names.get(task, str(task))] = {
            "fp32": sum(fp32[k] for k in ks) / len(ks),
            "int8": sum(int8[k] for k in ks) / len(ks),
            "only_int8": sum(int8[k] and not fp32[k] for k in ks),
            "only_fp32": sum(fp32[k] and not int8[k] for k in ks),
            "n": len(ks),
        }
    return {
        "fp32": _rate({k: fp32[k] for k in keys}),
        "int8": _rate({k: int8[k] for k in keys}),
        "pairs": len(keys),
        "both": a,
        "only_int8": b,
        "only_fp32": c,
        "neither": len(keys) - a - b - c,
        "diff_int8_minus_fp32": wald.diff,
        "diff_ci95": list(newcombe_paired_interval(a, b, c, len(keys) - a - b - c)),
        "diff_ci95_method": "Newcombe 1998 method 10 (hybrid score, paired)",
        "diff_ci95_wald": list(wald.ci95),
        "mcnemar_exact_p": wald.p_value,
        "discordant": [
            {"task": names.get(t, str(t)), "init": i, "int8": int8[(t, i)]}
            for t, i in keys
            if int8[(t, i)] != fp32[(t, i)]
        ],
        "per_task": per_task,
    }


def main(argv: list[str] | None = None) -> dict:
    from capfloor.deploy.quantize import DEFAULT_CALIB_FRAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--tasks", default="tabletop")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--strategy", default="temporal_ensembling")
    parser.add_argument("--calib-demos", help="int8 calibration demos where the checkpoint's are not here")
    parser.add_argument(
        "--with-torch", action="store_true", help="also PyTorch: this checkpoint's fp32 noise"
    )
    parser.add_argument("--out", help="also write the JSON here")
    args = parser.parse_args(argv)

    runtimes = ("onnx", "onnx-int8") + (("torch",) if args.with_torch else ())
    tmp = Path(tempfile.mkdtemp(prefix="int8-closed-loop-"))
    try:
        ckpt = checkpoint_for_calibration(Path(args.checkpoint), args.calib_demos, tmp)
        runs = {rt: _rollouts(ckpt, args, rt) for rt in runtimes}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    names = runs["onnx"][1]
    recorded = str(ckpt) == args.checkpoint
    out = {
        "checkpoint": args.checkpoint,
        "tasks": args.tasks,
        "strategy": args.strategy,
        "episodes_per_task": args.episodes,
        "calibration": {
            "demos": "the checkpoint's training dataset" if recorded else args.calib_demos,
            "windows": DEFAULT_CALIB_FRAMES,
        },
        **paired_summary(runs["onnx"][0], runs["onnx-int8"][0], names),
        "wall_s": {rt: r[2] for rt, r in runs.items()},
        "fp32_rounding_reference": ROUNDING_REFERENCE,
    }
    if args.with_torch:  # PyTorch against fp32 ONNX: what rounding alone flips on this checkpoint
        torch, onnx = runs["torch"][0], runs["onnx"][0]
        out["fp32_rounding_this_checkpoint"] = {
            "onnx_vs_torch_differing": sum(torch[k] != onnx[k] for k in torch.keys() & onnx.keys()),
            "torch": _rate(torch),
        }
    text = json.dumps(out)
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(text)
    return out


if __name__ == "__main__":
    main()
