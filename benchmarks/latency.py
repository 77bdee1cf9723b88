"""Latency, parameters and memory of every MINERVA preset and head; prints one JSON object.

    python benchmarks/latency.py                      # all presets, both heads, 2 threads
    python benchmarks/latency.py --presets minerva-0.5m --threads 2 --steps 200

Each entry is what ``capfloor bench <preset> --head <head> --json`` prints (LIBERO setting: two
views, 144 px images centre-cropped to 128, two observation steps, chunks of 16). All presets run
in this one process, so their ratios are comparable even when other work shares the CPU; the load
average before and after each is recorded beside it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def main(argv: list[str] | None = None) -> dict:
    from capfloor.bench import tune_process

    tuned = tune_process()  # before torch is imported, so the OpenMP setting takes effect
    from capfloor.bench import bench_policy, resolve_policy
    from minerva_models import PRESETS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="*", default=list(PRESETS))
    parser.add_argument("--heads", nargs="*", default=["l1", "flow"], choices=["l1", "flow"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args(argv)

    results: dict[str, dict] = {}
    for name in args.presets:
        for head in args.heads:
            policy, _ = resolve_policy(name, head=head)
            load_before = os.getloadavg()[0]
            r = bench_policy(policy, threads=args.threads, device=args.device, steps=args.steps)
            r["load_avg_before"], r["load_avg_after"] = round(load_before, 2), round(os.getloadavg()[0], 2)
            results.setdefault(name, {})[head] = r
            print(f"{name} {head}: {r['ms_per_control_step']:.2f} ms/step", file=sys.stderr)
    out = {
        "threads": args.threads,
        "device": args.device,
        "cpus": os.cpu_count(),
        **tuned,
        "presets": results,
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
