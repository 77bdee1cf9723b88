"""Where one control step's time goes; prints one JSON object.

    python benchmarks/profile_step.py --preset minerva-0.5m --head l1 --threads 2

Two views of the same step (temporal ensembling, incremental encoding, LIBERO setting):

- ``stages``: median CPU time (ms, calling thread) of each part, measured by running it alone: the
  CNN stem, each stride-2 layer and residual block, the keypoints, the rest of the encoder, the
  head, and the executor's own bookkeeping (the step minus encode and head).
- ``top_ops``: torch.profiler's operators by self CPU time over ``--steps`` control steps.

CPU time of the calling thread is robust to other processes sharing the machine (wall time is
not); with more than one thread the worker threads' time is not in it, so read stages at
``--threads 1`` and compare wall times only within one run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time


def _cpu_ms(fn, n: int, warmup: int = 5) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return round(statistics.median(times) * 1e3, 4)


def main(argv: list[str] | None = None) -> dict:
    from capfloor.deploy.bench import tune_process

    tuned = tune_process()
    import numpy as np
    import torch
    from torch.profiler import ProfilerActivity, profile

    from capfloor.deploy.bench import resolve_policy
    from minerva_models import make_executor
    from minerva_models.encoder import preprocess_images

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="minerva-0.5m")
    parser.add_argument("--head", default="l1", choices=["l1", "flow"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--compile", action="store_true", help="torch.compile the encoder and head")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    policy, _ = resolve_policy(args.preset, head=args.head)
    policy.eval()
    if args.compile:  # per-layer stages below stay eager; the step, encode and head are compiled
        policy.compile_hot_paths()
    cfg, enc = policy.config, policy.encoder
    rng = np.random.default_rng(0)
    s = cfg.image_size
    obs = {f"observation.images.{v}": rng.integers(0, 256, (s, s, 3), dtype=np.uint8) for v in cfg.views}
    obs["observation.state"] = np.zeros(cfg.state_dim, np.float32)
    n = args.steps
    stages: dict[str, float] = {}
    with torch.inference_mode():
        ex = make_executor("temporal_ensembling", policy)
        ex.reset(0)
        stages["control_step"] = _cpu_ms(lambda: ex.act(obs), n)
        imgs = torch.from_numpy(np.stack([obs[f"observation.images.{v}"] for v in cfg.views]))
        imgs = imgs.permute(0, 3, 1, 2)[None, None]  # (1, 1, V, 3, S, S)
        task = torch.zeros(1, dtype=torch.long)
        stages["encode_newest_frame"] = _cpu_ms(lambda: policy.encode_frames(imgs, task), n)
        feats = policy.encode_frames(imgs, task).expand(-1, cfg.n_obs_steps, -1, -1)
        state = torch.zeros(1, cfg.n_obs_steps, cfg.state_dim)
        stages["head"] = _cpu_ms(lambda: policy.predict_chunk_from_features(feats, state, task), n)
        stages["executor_overhead"] = round(
            stages["control_step"] - stages["encode_newest_frame"] - stages["head"], 4
        )
        crops = preprocess_images(imgs, cfg.image_size, cfg.crop_size, False, None)
        stages["encoder.preprocess"] = _cpu_ms(
            lambda: preprocess_images(imgs, cfg.image_size, cfg.crop_size, False, None), n
        )
        x = (crops.reshape(-1, 3, cfg.crop_size, cfg.crop_size) * 2 - 1).contiguous(
            memory_format=torch.channels_last
        )
        cond = (policy.task_embed(task)[:, None] + enc.view_embed[None]).reshape(x.shape[0], -1)
        # fold_bn=True: the BatchNorm-folded path that encode_frames takes under inference_mode
        stages["encoder.stem"] = _cpu_ms(lambda: enc.stem(x, True), n)
        h = enc.stem(x, True)
        for i, (down, blocks) in enumerate(zip(enc.downs, enc.stages, strict=True)):
            if i > 0:
                stages[f"encoder.stage{i + 1}.downsample"] = _cpu_ms(lambda d=down, z=h: d(z, True), n)
                h = down(h, True)
            for j, block in enumerate(blocks):
                stages[f"encoder.stage{i + 1}.block{j + 1} {tuple(h.shape[1:])}"] = _cpu_ms(
                    lambda b=block, z=h: b(z, cond, True), n
                )
                h = block(h, cond, True)
        stages["encoder.keypoints"] = _cpu_ms(lambda: enc.keypoints(h), n)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(n):
                ex.act(obs)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    top = [
        {
            "op": e.key,
            "calls_per_step": round(e.count / n, 2),
            "self_ms_per_step": round(e.self_cpu_time_total / n / 1e3, 4),
            "share": round(e.self_cpu_time_total / total, 4),
        }
        for e in events[:15]
    ]
    out = {
        "preset": args.preset,
        "head": args.head,
        "threads": args.threads,
        "compiled": args.compile,
        **tuned,
        "stages_cpu_ms": stages,
    }
    out["top_ops"] = top
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
