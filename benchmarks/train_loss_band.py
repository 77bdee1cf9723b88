"""Does a training change alter what the model learns? Loss curves and success against a seed band.

Issue 17's acceptance check for a change to the training step: the 2,000-step loss curve of a
tabletop run must stay inside the seed band of the step it replaces. This trains the quick study's
recipe (0.54M preset, L1 head, batch 32, lr 1e-3, 64 px crops) for every seed twice: ``baseline``,
``capfloor train``'s default step, and ``candidate``, the same with ``--candidate-args`` (default
``--no-history-grad``). Each is a ``capfloor train`` run of one torch thread, ``--jobs`` at a time,
each pinned to a core of its own; finished runs in ``--out`` are reused (rerun to resume).

Printed as JSON:

- per run: the mean loss over the last 500 steps, samples/s, and with ``--episodes`` the closed-loop
  successes over ``episodes x 20`` rollouts (``capfloor eval``, the same init states for every run);
- ``band``: per logged step, the baseline seeds' min..max of the loss (smoothed over 5 log records),
  and for each candidate seed the share of its smoothed points inside that band;
- ``verdict``: per candidate seed, whether its last-500-step loss lies inside the baseline seeds'
  range widened by that range's own width (with three seeds, a fourth draw of the same distribution
  falls outside the bare min..max half the time), and, with ``--episodes``, whether its success lies
  inside the baseline seeds' success range.

The loss alone is not enough: ``--no-history-grad`` kept its loss within 1 band width of the
baseline's (last-500-step loss 0.142-0.152 against 0.143-0.149) and lost 8 points of success
(391/600 against 439/600 rollouts, two of three seeds below the baseline's range; 2026-12-22).

    .venv/bin/python benchmarks/train_loss_band.py --seeds 0,1,2 --episodes 10 --out runs/loss-band
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

SMOOTH = 5  # log records per smoothed point (log_every 50: 250 steps)
LAST = 500  # steps of the final-loss mean


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "from capfloor.cli import main; main()", *args]


def _run(cmd: list[str], core: int, log: Path) -> None:
    """``cmd`` on one torch thread, pinned to ``core`` where the OS can pin, its output in ``log``."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    pin = (lambda: os.sched_setaffinity(0, {core})) if hasattr(os, "sched_setaffinity") else None
    with log.open("w") as out:
        subprocess.run(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, check=True, preexec_fn=pin)


def _curve(run_dir: Path) -> tuple[dict[int, float], dict]:
    records = [json.loads(x) for x in (run_dir / "log.jsonl").read_text().splitlines()]
    losses = {r["step"]: r["loss"] for r in records if "event" not in r}
    summary = next(r for r in records if r.get("event") == "summary")
    return losses, summary


def _smoothed(losses: dict[int, float], steps: list[int]) -> dict[int, float]:
    return {
        s: statistics.mean(losses[x] for x in steps[max(0, i - SMOOTH + 1) : i + 1])
        for i, s in enumerate(steps)
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--dataset", help="tabletop demos (default: data/tabletop, recorded on first use)")
    parser.add_argument(
        "--episodes", type=int, default=0, help="rollouts per task of each checkpoint (0: none)"
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="runs at a time, one core each")
    parser.add_argument("--out", default="runs/loss-band")
    parser.add_argument(
        "--candidate-args", default="--no-history-grad", help="capfloor train flags of the candidate step"
    )
    args = parser.parse_args()
    variants = {"baseline": [], "candidate": args.candidate_args.split()}
    seeds = [int(s) for s in args.seeds.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.dataset is None:  # record the default demos once, before the parallel runs race for them
        from capfloor.demos import default_demos_study, ensure_demos
        from capfloor.tasksets import get_taskset

        taskset = get_taskset("tabletop")
        ensure_demos(default_demos_study("tabletop", taskset), taskset)

    jobs = [(name, seed) for seed in seeds for name in variants]
    free = list(range(args.jobs))  # the cores no run holds

    def job(item: tuple[str, int]) -> None:
        name, seed = item
        core = free.pop(0)
        try:
            cmd = [
                *("train", "--tasks", "tabletop", "--model", "minerva-0.5m", "--head", "l1"),
                *("--steps", str(args.steps), "--batch-size", "32", "--lr", "1e-3", "--seed", str(seed)),
                *("--out", str(out / f"{name}_{seed}"), "--quiet", *variants[name]),
                *(("--dataset", args.dataset) if args.dataset else ()),
            ]
            _run(_cli(*cmd), core, out / f"{name}_{seed}.log")
            if args.episodes and not (out / f"eval_{name}_{seed}.json").is_file():
                ev = ["eval", str(out / f"{name}_{seed}" / "checkpoint"), "--tasks", "tabletop"]
                ev += [
                    "--episodes",
                    str(args.episodes),
                    "--quiet",
                    "--out",
                    str(out / f"eval_{name}_{seed}.json"),
                ]
                _run(_cli(*ev), core, out / f"eval_{name}_{seed}.log")
        finally:
            free.append(core)

    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(job, jobs))

    curves = {f"{n}_{s}": _curve(out / f"{n}_{s}") for n, s in jobs}
    steps = sorted(set.intersection(*(set(c[0]) for c in curves.values())))
    smooth = {k: _smoothed(c[0], steps) for k, c in curves.items()}
    runs = {}
    rates = {}
    for key, (losses, summary) in curves.items():
        run = {
            "last_loss": round(statistics.mean(v for s, v in losses.items() if s > steps[-1] - LAST), 4),
            "samples_per_s": round(summary["samples_per_s"], 1),
        }
        result = out / f"eval_{key}.json"
        if result.is_file():
            data = json.loads(result.read_text())
            run["successes"] = f"{data['successes']}/{data['n_rollouts']}"
            rates[key] = data["successes"] / data["n_rollouts"]
        runs[key] = run
    base = [f"baseline_{s}" for s in seeds]
    cands = [f"candidate_{s}" for s in seeds]
    inside = {}
    for key in cands:
        lo_hi = [(min(smooth[b][s] for b in base), max(smooth[b][s] for b in base)) for s in steps]
        hits = sum(lo <= smooth[key][s] <= hi for s, (lo, hi) in zip(steps, lo_hi, strict=True))
        inside[key] = round(hits / len(steps), 3)
    lasts = [runs[b]["last_loss"] for b in base]
    lo, hi = min(lasts), max(lasts)
    width = hi - lo
    verdict = {k: {"loss": lo - width <= runs[k]["last_loss"] <= hi + width} for k in cands}
    band = {"baseline_last_loss": [lo, hi], "smoothed_points": len(steps), "share_inside": inside}
    if len(rates) == len(runs):
        band["baseline_success"] = [min(rates[b] for b in base), max(rates[b] for b in base)]
        for k in cands:
            verdict[k]["success"] = band["baseline_success"][0] <= rates[k] <= band["baseline_success"][1]
    print(
        json.dumps(
            {
                "benchmark": "train_loss_band",
                "steps": args.steps,
                "seeds": seeds,
                "runs": runs,
                "band": band,
                "verdict": verdict,
                "cpu_count": os.cpu_count(),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
