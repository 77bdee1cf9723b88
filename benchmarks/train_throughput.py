"""Training throughput (samples/s): today's training step against the adopted one, or whole runs.

``--compare`` (the issue-17 measurement) times training steps of each variant on the same data and
threads, alternating round by round between a process for ``before`` and one for the others (malloc's
settings hold per process), at the tabletop resolution (images 72, crops 64) and at the LIBERO
resolution (images 144, crops 128):

- ``before``: the step as capfloor trained before issue 17 (eager, AdamW's default for-loop, glibc's
  default malloc, which maps every buffer over 32 MiB afresh).
- ``after``: the step ``capfloor train`` takes by default now (fused AdamW, freed memory kept in the
  heap: :mod:`capfloor.common.cpu_memory`).
- ``no_history_grad`` (with ``--with-no-history-grad``): the ``after`` step with the older
  observation frames encoded without autograd (``--no-history-grad``; not the default: it lowers
  closed-loop success, ``benchmarks/train_loss_band.py``).
- ``bf16`` (with ``--with-bf16``): the ``after`` step with the forward under CPU autocast to
  bfloat16 (what AVX512-BF16 or AMX hardware would speed up; emulated elsewhere).
- ``compile`` (with ``--with-compile``): the step with :meth:`MinervaPolicy.compile_hot_paths`,
  the ``--compile`` option; its compile time is reported apart (minutes on a loaded 2-core CPU).

Each variant's rate is the median over rounds of ``batch * steps / seconds``; ``speedup`` is
``after / before`` (``cpu_speedup``: the same ratio of the main thread's CPU time per step).
Batches are assembled before timing (the data path is measured without ``--compare``:
``data_wait_share``). Without ``--dataset`` it records a small tabletop dataset itself
(two demos per task, at 64 px and at 128 px). Prints one JSON object::

    .venv/bin/python benchmarks/train_throughput.py --compare
    .venv/bin/python benchmarks/train_throughput.py --dataset data/tabletop --steps 30 --threads 1,2

Without ``--compare``: whole ``capfloor.train.train`` runs of ``--steps`` steps per resolution and
thread count (data loading and logging included).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from capfloor.tasksets import get_taskset
from capfloor.train import TrainConfig, build_model_config, train

RESOLUTIONS = {"tabletop": (72, 64), "libero": (144, 128)}
CAMERA_RESOLUTIONS = {"tabletop": 64, "libero": 128}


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


def _step_fn(policy, fused_adamw: bool, bf16: bool = False, history_grad: bool = True):
    """One optimiser step as ``capfloor.train.train`` takes it (loss, backward, clip at 10, AdamW);
    ``bf16``: the forward under CPU autocast to bfloat16 (convolutions and matmuls in bf16)."""
    policy.history_grad = history_grad
    optimizer = torch.optim.AdamW(
        policy.parameters(), lr=1e-4, weight_decay=1e-4, **({"fused": True} if fused_adamw else {})
    )
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16)

    def step(batch) -> float:
        with autocast:
            out = policy.compute_loss(batch)
        value = float(out["loss"].detach())
        optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        optimizer.step()
        return value

    return step


def _time_variants(spec: dict) -> dict:
    """In this process: time ``spec["variants"]`` interleaved for ``spec["rounds"]`` rounds; returns
    per variant the samples/s and main-thread CPU ms per step of each round (and compile seconds)."""
    from capfloor.common.cpu_memory import retain_freed_memory
    from capfloor.data import WindowSampler, load_demos
    from capfloor.train.loop import _to_device
    from minerva_models import MinervaPolicy

    if spec["retain_memory"]:  # before anything large is allocated, as capfloor.train.train does
        retain_freed_memory()
    ts = get_taskset(spec["tasks"])
    model = build_model_config(spec["model"], ts, head=spec["head"]).replace(
        image_size=spec["image_size"], crop_size=spec["crop_size"]
    )
    torch.set_num_threads(spec["threads"])
    data = load_demos(spec["dataset"], ts, spec["image_size"], progress=False, crop_size=spec["crop_size"])
    sampler = WindowSampler(data, model.n_obs_steps, model.chunk_size, spec["batch_size"], seed=0)
    batches = [_to_device(sampler.batch(i), torch.device("cpu")) for i in range(spec["steps"])]

    def policy():
        p = MinervaPolicy(model, seed=0)
        p.set_normalization(data.stats)
        return p.train()

    make = {
        "before": lambda: _step_fn(policy(), fused_adamw=False),
        "after": lambda: _step_fn(policy(), fused_adamw=True),
        "bf16": lambda: _step_fn(policy(), fused_adamw=True, bf16=True),
        "no_history_grad": lambda: _step_fn(policy(), fused_adamw=True, history_grad=False),
        "compile": lambda: _step_fn(policy().compile_hot_paths(), fused_adamw=True),
    }
    variants = {key: make[key]() for key in spec["variants"]}
    out: dict = {key: {"samples_per_s": [], "cpu_ms": []} for key in variants}
    for key, fn in variants.items():  # warm-up: allocator, oneDNN primitive caches (and compile)
        t0 = time.perf_counter()
        fn(batches[0])
        if key == "compile":
            out[key]["first_step_s_incl_compile"] = round(time.perf_counter() - t0, 1)
        fn(batches[1 % len(batches)])
    for _ in range(spec["rounds"]):
        for key, fn in variants.items():
            t0, c0 = time.perf_counter(), time.thread_time()
            for batch in batches:
                fn(batch)
            out[key]["samples_per_s"].append(spec["batch_size"] * len(batches) / (time.perf_counter() - t0))
            out[key]["cpu_ms"].append(1e3 * (time.thread_time() - c0) / len(batches))
    return out


def _compare(args, name: str, dataset: str, image_size: int, crop_size: int, threads: int) -> dict:
    """``before`` (glibc's default malloc, AdamW's for-loop) against ``after`` (what capfloor.train
    does: freed memory kept in the heap, fused AdamW), each in processes of its own (malloc's settings
    are per process and a heap grown by one variant would serve the other), alternated round by round."""
    spec = {
        "tasks": args.tasks,
        "model": args.model,
        "head": args.head,
        "dataset": dataset,
        "image_size": image_size,
        "crop_size": crop_size,
        "threads": threads,
        "batch_size": args.batch_size,
        "steps": args.steps,
        "rounds": 1,
    }
    groups = [{"variants": ["before"], "retain_memory": False}]
    after = ["after"] + (["bf16"] if args.with_bf16 else [])
    after += ["no_history_grad"] if args.with_no_history_grad else []
    groups.append({"variants": after, "retain_memory": True})
    runs: dict[str, dict] = {}

    def child(extra: dict) -> None:
        done = subprocess.run(
            [sys.executable, __file__, "--child", json.dumps({**spec, **extra})],
            capture_output=True,
            text=True,
            check=True,
        )
        for key, res in json.loads(done.stdout.strip().splitlines()[-1]).items():
            run = runs.setdefault(key, {"samples_per_s": [], "cpu_ms": []})
            run["samples_per_s"] += res["samples_per_s"]
            run["cpu_ms"] += res["cpu_ms"]
            if "first_step_s_incl_compile" in res:
                run["first_step_s_incl_compile"] = res["first_step_s_incl_compile"]

    load0 = os.getloadavg()[0]
    for _ in range(args.rounds):
        for group in groups:
            child(group)
    if args.with_compile:  # compiled once, then timed for every round in its one process
        child({"variants": ["compile"], "retain_memory": True, "rounds": args.rounds})
    out = {
        "resolution": name,
        "image_size": image_size,
        "crop_size": crop_size,
        "threads": threads,
        "batch_size": args.batch_size,
        "steps_per_round": args.steps,
        "rounds": args.rounds,
    }
    for key, run in runs.items():
        out[key] = {
            "samples_per_s": round(statistics.median(run["samples_per_s"]), 2),
            "samples_per_s_rounds": [round(r, 2) for r in run["samples_per_s"]],
            # CPU time of the calling thread: robust to other processes, but without worker threads
            "main_thread_cpu_ms_per_step": round(statistics.median(run["cpu_ms"]), 2),
        }
        if "first_step_s_incl_compile" in run:
            out[key]["first_step_s_incl_compile"] = run["first_step_s_incl_compile"]
    out["speedup"] = round(out["after"]["samples_per_s"] / out["before"]["samples_per_s"], 3)
    # the main thread's CPU time per step does not count time the OS gave to other processes: on a
    # shared machine it is the steadier ratio (exact at one thread; worker threads not counted)
    out["cpu_speedup"] = round(
        out["before"]["main_thread_cpu_ms_per_step"] / out["after"]["main_thread_cpu_ms_per_step"], 3
    )
    for key in ("compile", "bf16", "no_history_grad"):
        if key in out:
            out[f"{key}_speedup"] = round(out[key]["samples_per_s"] / out["before"]["samples_per_s"], 3)
    out.update({"load_avg_before": round(load0, 2), "load_avg_after": round(os.getloadavg()[0], 2)})
    return out


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--child":  # one process of --compare
        print(json.dumps(_time_variants(json.loads(sys.argv[2]))))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", action="store_true", help="time before/after steps in one process")
    parser.add_argument("--dataset", help="tabletop demo dataset (default: record 2 demos per task)")
    parser.add_argument("--tasks", default="tabletop")
    parser.add_argument("--model", default="minerva-0.5m")
    parser.add_argument("--head", default="l1")
    parser.add_argument("--batch-size", type=int, default=None, help="default: 32 with --compare, else 128")
    parser.add_argument(
        "--steps", type=int, default=None, help="default: 4 per round with --compare, else 30"
    )
    parser.add_argument("--rounds", type=int, default=5, help="--compare: interleaved rounds per variant")
    parser.add_argument("--with-compile", action="store_true", help="--compare: also time --compile")
    parser.add_argument(
        "--with-bf16", action="store_true", help="--compare: also time bf16 CPU autocast (AVX512-BF16/AMX)"
    )
    parser.add_argument(
        "--with-no-history-grad",
        action="store_true",
        help="--compare: also time the step with the older frames encoded without autograd",
    )
    parser.add_argument("--skip", type=int, default=5, help="warm-up steps left out of the rates")
    parser.add_argument("--threads", default=None, help="torch thread counts (default: 2 with --compare)")
    parser.add_argument("--resolutions", default="tabletop,libero")
    parser.add_argument(
        "--libero-dataset",
        help="demos rendered at 128 px or more for the LIBERO resolution (default: record 2 per task)",
    )
    args = parser.parse_args()
    args.batch_size = args.batch_size or (32 if args.compare else 128)
    args.steps = args.steps or (4 if args.compare else 30)
    args.threads = args.threads or ("2" if args.compare else "1,2")
    names = args.resolutions.split(",")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        datasets = {"tabletop": args.dataset, "libero": args.libero_dataset}
        for name in names:
            if datasets[name] is None:
                # The trainer refuses frames smaller than the crop, so each resolution needs demos
                # rendered at its camera size; a few per task are enough for a throughput measurement.
                from capfloor.demos import record_demos

                datasets[name] = str(Path(tmp) / f"demos{CAMERA_RESOLUTIONS[name]}")
                record_demos(
                    get_taskset(args.tasks),
                    datasets[name],
                    2,
                    resolution=CAMERA_RESOLUTIONS[name],
                    progress=False,
                )
        measure = _compare if args.compare else _measure
        for name in names:
            image_size, crop_size = RESOLUTIONS[name]
            for threads in (int(t) for t in args.threads.split(",")):
                runs.append(measure(args, name, datasets[name], image_size, crop_size, threads))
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
    if args.compare:  # the keys, for the first run (tabletop resolution, first thread count)
        first = runs[0]
        out.update({"before": first["before"], "after": first["after"], "speedup": first["speedup"]})
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
