"""Training throughput beside a busy neighbour: libgomp's default wait policy against sleeping threads.

A user's machine is never idle. This times ``benchmarks/train_throughput.py`` runs (whole
``capfloor.train.train`` steps, 0.54M preset, L1 head, 64 px, batch 32) in fresh processes, each
variant once per round and the rounds interleaved, so that a drift of the machine's speed hits all
variants alike:

- ``idle_default`` / ``busy_default``: 2 torch threads, ``OMP_WAIT_POLICY`` unset (libgomp spins a
  while between parallel regions); ``busy_*`` runs beside one single-thread busy Python loop at normal
  priority, started before and stopped after the run;
- ``idle_passive`` / ``busy_passive``: 2 threads with ``OMP_WAIT_POLICY=PASSIVE``, what the training
  commands set (:mod:`capfloor.common.threads`);
- ``busy_one_thread``: 1 thread beside the neighbour (what a thread count picked from the load would do);
- ``two_seeds_one_thread_each``: two 1-thread runs at once (two seeds of one size trained side by
  side, as ``capfloor search --workers 2`` does); its rate is the sum of both, against
  ``idle_default`` (one 2-thread run at a time).

Prints one JSON object: each variant's median samples/s over rounds and its rounds, and the ratios
``before`` (busy_default / idle_default) and ``after`` (busy_passive / idle_default, and
busy_passive / idle_passive)::

    .venv/bin/python benchmarks/train_beside_busy.py --dataset data/tabletop --rounds 2
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).parent
VARIANTS = {  # name: (threads, OMP_WAIT_POLICY or None, busy neighbour)
    "idle_default": (2, None, False),
    "busy_default": (2, None, True),
    "idle_passive": (2, "PASSIVE", False),
    "busy_passive": (2, "PASSIVE", True),
    "busy_one_thread": (1, None, True),
}


def _command(args, threads: int) -> list[str]:
    return [
        sys.executable,
        str(HERE / "train_throughput.py"),
        "--resolutions",
        "tabletop",
        "--batch-size",
        "32",
        "--steps",
        str(args.steps),
        "--threads",
        str(threads),
    ] + (["--dataset", args.dataset] if args.dataset else [])


def _env(policy: str | None) -> dict[str, str]:
    env = {
        k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "CAPFLOOR_SET_OMP_WAIT_POLICY")
    }
    return {**env, "OMP_WAIT_POLICY": policy} if policy else env


def _rate(stdout: str) -> float:
    return float(json.loads(stdout)["runs"][0]["samples_per_s"])


def _run(args, threads: int, policy: str | None, busy: bool) -> float:
    neighbour = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        run = subprocess.run(
            _command(args, threads), env=_env(policy), capture_output=True, text=True, check=True
        )
    finally:
        if neighbour is not None:
            neighbour.terminate()
            neighbour.wait()
    return _rate(run.stdout)


def _run_pair(args) -> float:
    """Two 1-thread runs started together; the sum of their rates."""
    pair = [
        subprocess.Popen(_command(args, 1), env=_env(None), stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    return sum(_rate(p.communicate()[0]) for p in pair)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", help="tabletop demos (default: train_throughput.py records 2 per task)")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    rates: dict[str, list[float]] = {name: [] for name in [*VARIANTS, "two_seeds_one_thread_each"]}
    load0 = os.getloadavg()[0]
    for _ in range(args.rounds):
        for name, (threads, policy, busy) in VARIANTS.items():
            rates[name].append(round(_run(args, threads, policy, busy), 1))
            print(f"{name}: {rates[name][-1]} samples/s", file=sys.stderr)
        rates["two_seeds_one_thread_each"].append(round(_run_pair(args), 1))
    median = {name: statistics.median(r) for name, r in rates.items()}
    out = {
        "benchmark": "train_beside_busy",
        "model": "minerva-0.5m",
        "head": "l1",
        "batch_size": 32,
        "steps": args.steps,
        "cpu_count": os.cpu_count(),
        "samples_per_s": median,
        "rounds": rates,
        "before_busy_over_idle": round(median["busy_default"] / median["idle_default"], 3),
        "after_busy_over_idle_default": round(median["busy_passive"] / median["idle_default"], 3),
        "after_busy_over_idle_passive": round(median["busy_passive"] / median["idle_passive"], 3),
        "idle_passive_over_default": round(median["idle_passive"] / median["idle_default"], 3),
        "two_seeds_over_one_at_a_time": round(
            median["two_seeds_one_thread_each"] / median["idle_default"], 3
        ),
        "load_avg_before": round(load0, 2),
        "load_avg_after": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
