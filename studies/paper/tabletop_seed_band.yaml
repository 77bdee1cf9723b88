# Tabletop twin of seed_band.yaml, sized for a 2-core CPU: three seeds of the 0.54M (L1) on the 20
# tabletop tasks, 50 demos per task and 12,000 steps of batch 32. Measured here on 2026-12-20 (all 50
# init states, 1,000 rollouts per seed): 94.1 / 95.1 / 95.5%, a band of +-0.7 points, 94.9% [94.1, 95.6]
# pooled. Paper figure: the +-1-point band of Table II.
name: tabletop-seed-band
tasks: tabletop
figure: "Table II (tab:ablations) seed band, on tabletop"
seeds: [0, 1, 2]
baseline: minerva_0.54m
model: minerva-0.5m
head: l1
train: {dataset: data/tabletop50, steps: 12000, batch_size: 32, lr: 1.0e-3, checkpoint_every: 2000}
demos: {episodes_per_task: 50}
# Rollouts run on ONNX Runtime: 2.4x faster than PyTorch here, with the same outcomes (the 0.54M L1 at
# 12,000 steps, all 1,000 tabletop rollouts: 261 s against 639 s, 941 against 940 successes, 995
# identical, one flipped, McNemar p = 1.0).
eval: {episodes: 50, workers: 2, runtime: onnx}
throughput:
  train_steps_per_s: 3.2
  rollout_steps_per_s: 180
  mean_length: 0.5
  source: "measured on a 2-core AMD EPYC (Zen 5), 2026-12-19: the 0.54M L1 trained at 3.2 steps/s of batch 32 (101.6 samples/s, one thread, a second training on the other core), and its ONNX rollouts ran at 179 env steps/s per core (1,000 rollouts of 46.7 steps in 261 s, two workers on one core)"
variants:
  - {name: minerva_0.54m, paper: 95.75, paper_note: "paper's LIBERO 0.54M L1; band +-1 pt"}
