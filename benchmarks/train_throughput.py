"""Training throughput (samples/s) and the share of step time spent waiting for data.

Trains a preset for a few steps on a tabletop demo dataset at the tabletop resolution (images 72,
crops 64) and at the LIBERO resolution (images 144, crops 128, from tabletop demos rendered at 128 px:
``--libero-dataset``, or two per task recorded into a temporary directory), for each torch thread
count asked for. The first ``--skip`` steps (allocator and cache warm-up) are excluded. Prints one
JSON object.

    .venv/bin/python benchmarks/train_throughput.py --dataset data/tabletop --steps 30 --threads 1,2
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import torch

from capfloor.tasksets import get_taskset
from capfloor.train import TrainConfig, build_model_config, train

RESOLUTIONS = {"tabletop": (72, 64), "libero": (144, 128)}


def _measure(args, name: str, dataset: str, image_size: int, crop_size: int, threads: int) -> dict:
    ts = get_taskset(args.tasks)
    model = build_model_config(args.model, ts, head=args.head).replace(
        image_size=image_size, crop_size=crop_size
    )
    cfg = TrainConfig(
        tasks=args.tasks,
        dataset=dataset,
        model=model,
        steps=args.steps,
        batch_size=args.batch_size,
        log_every=1,
        checkpoint_every=10**9,
        seed=0,
    )
    torch.set_num_threads(threads)
    with tempfile.TemporaryDirectory() as tmp:
        load0 = os.getloadavg()[0]
        start = time.perf_counter()
        train(cfg, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - start
        records = [json.loads(x) for x in (Path(tmp) / "run" / "log.jsonl").read_text().splitlines()]
    steps = [r for r in records if "event" not in r][args.skip :]
    summary = records[-1]
    # log_every=1: each record's samples_per_s covers exactly one step (wait + compute + logging)
    sps = [r["samples_per_s"] for r in steps]
    step_s = [args.batch_size / s for s in sps]
    return {
        "resolution": name,
        "image_size": image_size,
        "crop_size": crop_size,
        "threads": threads,
        "params": summary["params"],
        "samples_per_s": args.batch_size * len(step_s) / sum(step_s),
        "step_ms_median": 1000 * sorted(step_s)[len(step_s) // 2],
        "data_wait_share": summary["data_wait_share"],
        "wall_s_incl_setup": wall,
        "load_avg_before": load0,
        "load_avg_after": os.getloadavg()[0],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="tabletop demo dataset (capfloor demos)")
    parser.add_argument("--tasks", default="tabletop")
    parser.add_argument("--model", default="minerva-0.5m")
    parser.add_argument("--head", default="l1")
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--skip", type=int, default=5, help="warm-up steps left out of the rates")
    parser.add_argument("--threads", default="1,2", help="torch intra-op thread counts to try")
    parser.add_argument("--resolutions", default="tabletop,libero")
    parser.add_argument(
        "--libero-dataset",
        help="demos rendered at 128 px or more for the LIBERO resolution (default: record 2 per task)",
    )
    args = parser.parse_args()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        datasets = {"tabletop": args.dataset, "libero": args.libero_dataset}
        if "libero" in args.resolutions.split(",") and not args.libero_dataset:
            # The trainer refuses frames smaller than the crop, so LIBERO-sized inputs need demos
            # rendered at LIBERO's camera size; a few per task are enough for a throughput measurement.
            from capfloor.demos import record_demos

            datasets["libero"] = str(Path(tmp) / "demos128")
            record_demos(get_taskset(args.tasks), datasets["libero"], 2, resolution=128, progress=False)
        for name in args.resolutions.split(","):
            image_size, crop_size = RESOLUTIONS[name]
            for threads in (int(t) for t in args.threads.split(",")):
                runs.append(_measure(args, name, datasets[name], image_size, crop_size, threads))
    out = {
        "benchmark": "train_throughput",
        "model": args.model,
        "head": args.head,
        "batch_size": args.batch_size,
        "steps": args.steps,
        "cpu_count": os.cpu_count(),
        "cuda": torch.cuda.is_available(),
        "runs": runs,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
