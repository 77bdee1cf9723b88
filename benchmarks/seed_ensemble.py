"""Several training seeds of one candidate in one process: torch.func.vmap over stacked models against
capfloor's step taken for each seed in turn.

The seed-level decision trains every size on two to four seeds. This asks whether those seeds train
faster per seed when stacked into one step (``torch.func.stack_module_state`` + ``vmap`` over
``MinervaPolicy._loss_core``, one fused AdamW over the stacked weights, the gradient clipped per
seed). vmap turns a convolution with per-seed weights into one grouped convolution, so this also
measures the grouped-convolution ensemble.

vmap cannot run the encoder as capfloor trains it: torch cannot query a channels-last layout inside
vmap (``is_contiguous(memory_format=torch.channels_last)`` is not implemented there in torch 2.10),
and the encoder keeps its maps channels-last because oneDNN's depthwise kernels are much faster on
them. The vmap variant therefore runs the encoder's own code with the channels-last layout swapped
for the default one (the two source lines are rewritten in this process only, and the benchmark stops
if they are not found). Variants, each in a process of its own, interleaved round by round:

- ``sequential``: each seed's step as ``capfloor.train`` takes it (channels-last, fused AdamW, clip
  at 10), one seed after another;
- ``sequential_nchw``: the same with the encoder's default layout (what the layout alone costs);
- ``vmap``: the stacked step, default layout.

Inputs are random batches of the tabletop layout (two 72 px views cropped to 64, batch 32 per seed):
a step's cost does not depend on pixel values. Per variant: ``cpu_ms_per_sample`` (the process's CPU
time per sample of one seed, the figure that holds when other work shares the cores) and
``samples_per_s_per_seed`` (wall clock), medians over rounds; ``vmap_cpu_ratio`` is vmap's CPU per
sample over the sequential one (below 1: vmap is cheaper per seed). Prints one JSON object::

    .venv/bin/python benchmarks/seed_ensemble.py --presets minerva-0.09m,minerva-0.5m --seeds 2 --threads 1
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import subprocess
import sys
import time

VARIANTS = ("sequential", "sequential_nchw", "vmap")
# the two lines of minerva_models/encoder.py that put the maps channels-last
_LAYOUT_LINES = {
    "if not x.is_contiguous(memory_format=torch.channels_last):": "if False:  # the matmul path, any layout",
    "memory_format=torch.channels_last": "memory_format=torch.contiguous_format",
}


def _default_layout_encoder() -> None:
    """Re-run minerva_models.encoder's source with the default memory layout in this process, and point
    the policy module at the new classes."""
    import minerva_models.encoder as enc
    import minerva_models.policy as pol

    src = inspect.getsource(enc)
    for old, new in _LAYOUT_LINES.items():
        if old not in src:
            sys.exit(f"seed_ensemble: minerva_models/encoder.py no longer has {old!r}; update _LAYOUT_LINES")
        src = src.replace(old, new)
    exec(compile(src, enc.__file__, "exec"), enc.__dict__)  # our own module, rewritten above
    for name, obj in vars(pol).copy().items():
        if isinstance(obj, type) and obj.__module__ == enc.__name__:
            setattr(pol, name, getattr(enc, name))


def _time(spec: dict) -> dict:
    """In this process: ``spec["steps"]`` steps of ``spec["variant"]`` for ``spec["seeds"]`` seeds."""
    if spec["variant"] != "sequential":
        _default_layout_encoder()
    import torch
    from torch.func import functional_call, stack_module_state, vmap

    from capfloor.common.cpu_memory import retain_freed_memory
    from capfloor.tasksets import get_taskset
    from capfloor.train import build_model_config
    from minerva_models import MinervaPolicy

    retain_freed_memory()  # as capfloor.train.train does
    torch.set_num_threads(spec["threads"])
    k, b = spec["seeds"], spec["batch_size"]
    cfg = build_model_config(spec["preset"], get_taskset("tabletop"), head="l1").replace(
        image_size=72, crop_size=64
    )
    policies = [MinervaPolicy(cfg, seed=s).train() for s in range(k)]
    gen = torch.Generator().manual_seed(0)

    def batch() -> dict:
        t, v = cfg.n_obs_steps, cfg.n_views
        return {
            "images": torch.randint(0, 255, (b, t, v, 3, 72, 72), dtype=torch.uint8, generator=gen),
            "state": torch.randn(b, t, cfg.state_dim, generator=gen),
            "actions": torch.rand(b, cfg.chunk_size, cfg.action_dim, generator=gen) * 2 - 1,
            "task": torch.randint(0, cfg.n_tasks, (b,), generator=gen),
            "valid": torch.ones(b, cfg.chunk_size),
            "weight": torch.ones(b),
        }

    batches = [[batch() for _ in range(k)] for _ in range(4)]

    class Loss(torch.nn.Module):
        def __init__(self, policy: MinervaPolicy):
            super().__init__()
            self.policy = policy

        def forward(self, inputs: dict, offsets: tuple) -> torch.Tensor:
            noise = {"offsets": offsets, "head": {}}
            return self.policy._loss_core({**inputs, "progress": None}, noise, None, True, 1.0)["loss"]

    if spec["variant"] == "vmap":
        params, buffers = stack_module_state([Loss(p) for p in policies])
        leaves = list(params.values())
        optimizer = torch.optim.AdamW(leaves, lr=1e-4, weight_decay=1e-4, fused=True)
        stacked_loss = vmap(lambda pr, bu, x, off: functional_call(Loss(policies[0]), (pr, bu), (x, off)))

        def step(seed_batches: list[dict]) -> None:
            offs = [p._draw_crop_offsets(b, None) for p in policies]
            off = tuple(torch.stack([o[i] for o in offs]) for i in range(len(offs[0])))
            x = {key: torch.stack([sb[key] for sb in seed_batches]) for key in seed_batches[0]}
            loss = stacked_loss(params, buffers, x, off).sum()  # seeds are independent: each slice's grad
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grads = [w.grad for w in leaves if w.grad is not None]
            norms = torch.stack([g.pow(2).reshape(k, -1).sum(1) for g in grads]).sum(0).sqrt()
            scale = (10.0 / (norms + 1e-6)).clamp(max=1.0)  # clip_grad_norm_(10) per seed
            for g in grads:
                g.mul_(scale.reshape(k, *[1] * (g.ndim - 1)))
            optimizer.step()
    else:
        losses = [Loss(p) for p in policies]
        optimizers = [
            torch.optim.AdamW(p.parameters(), lr=1e-4, weight_decay=1e-4, fused=True) for p in policies
        ]

        def step(seed_batches: list[dict]) -> None:
            for loss_fn, p, opt, x in zip(losses, policies, optimizers, seed_batches, strict=True):
                loss = loss_fn(x, p._draw_crop_offsets(b, None))
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(p.parameters(), 10.0)
                opt.step()

    check: dict = {}
    if spec["variant"] == "vmap":  # the stacked loss is each seed's own loss
        offs = [p._draw_crop_offsets(b, None) for p in policies]
        off = tuple(torch.stack([o[i] for o in offs]) for i in range(len(offs[0])))
        x = {key: torch.stack([sb[key] for sb in batches[0]]) for key in batches[0][0]}
        with torch.no_grad():
            stacked = stacked_loss(params, buffers, x, off)
            each = torch.stack([Loss(p)(sb, o) for p, sb, o in zip(policies, batches[0], offs, strict=True)])
        check["loss_max_abs_diff"] = float((stacked - each).abs().max())
    for seed_batches in batches[:2]:  # warm-up: allocator, oneDNN primitive caches
        step(seed_batches)
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(spec["steps"]):
        step(batches[i % len(batches)])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    samples = b * spec["steps"]  # per seed
    return {
        "params": sum(w.numel() for w in policies[0].parameters()),
        "cpu_ms_per_sample": 1e3 * cpu / (samples * k),
        "samples_per_s_per_seed": samples / wall,
        **check,
    }


def main() -> None:
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        print(json.dumps(_time(json.loads(sys.argv[2]))))
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default="minerva-0.09m,minerva-0.5m")
    parser.add_argument("--seeds", type=int, default=2, help="seeds stacked per step")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process")
    parser.add_argument("--batch-size", type=int, default=32, help="per seed")
    parser.add_argument("--steps", type=int, default=10, help="timed steps per round")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    if args.seeds < 2:
        parser.error(f"--seeds {args.seeds}: stacking needs at least 2 seeds")
    env = {**os.environ, "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
    load0 = os.getloadavg()[0]
    out: dict = {}
    for preset in args.presets.split(","):
        runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
        for _ in range(args.rounds):
            for variant in VARIANTS:
                spec = {
                    "variant": variant,
                    "preset": preset,
                    "seeds": args.seeds,
                    "threads": args.threads,
                    "batch_size": args.batch_size,
                    "steps": args.steps,
                }
                done = subprocess.run(
                    [sys.executable, __file__, "--child", json.dumps(spec)],
                    capture_output=True,
                    text=True,
                    env=env,
                    check=True,
                )
                runs[variant].append(json.loads(done.stdout.strip().splitlines()[-1]))
        row: dict = {"params": runs["sequential"][0]["params"]}
        for variant, rounds in runs.items():
            row[variant] = {
                key: round(statistics.median(r[key] for r in rounds), 3)
                for key in ("cpu_ms_per_sample", "samples_per_s_per_seed")
            } | {"cpu_ms_per_sample_rounds": [round(r["cpu_ms_per_sample"], 3) for r in rounds]}
        row["vmap_cpu_ratio"] = round(
            row["vmap"]["cpu_ms_per_sample"] / row["sequential"]["cpu_ms_per_sample"], 3
        )
        row["layout_cpu_ratio"] = round(
            row["sequential_nchw"]["cpu_ms_per_sample"] / row["sequential"]["cpu_ms_per_sample"], 3
        )
        row["vmap_loss_max_abs_diff"] = max(r["loss_max_abs_diff"] for r in runs["vmap"])
        out[preset] = row
    print(
        json.dumps(
            {
                "benchmark": "seed_ensemble",
                "seeds": args.seeds,
                "threads": args.threads,
                "batch_size": args.batch_size,
                "steps": args.steps,
                "rounds": args.rounds,
                "cpu_count": os.cpu_count(),
                "load_avg_before": round(load0, 2),
                "load_avg_after": round(os.getloadavg()[0], 2),
                "presets": out,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
