# Tabletop twin of seed_band.yaml, sized for a 2-core CPU: three seeds of the 0.54M (L1) on the 20
# tabletop tasks, 50 demos per task and 12,000 steps of batch 32, the budget at which the 0.54M
# reached 95.6% [94.1, 96.7] over 1,000 rollouts (README, task-set version 2). Paper figure: the
# +-1-point band of Table II.
name: tabletop-seed-band
tasks: tabletop
figure: "Table II (tab:ablations) seed band, on tabletop"
seeds: [0, 1, 2]
baseline: minerva_0.54m
model: minerva-0.5m
head: l1
train: {dataset: data/tabletop50, steps: 12000, batch_size: 32, lr: 1.0e-3, checkpoint_every: 2000}
demos: {episodes_per_task: 50}
# Rollouts run on ONNX Runtime: 5.8x faster than PyTorch here (1,000 tabletop rollouts in 198 s against
# 1,157 s, one worker), with the same success rate (743 vs 742 of 1,000, McNemar p = 1.0).
eval: {episodes: 50, workers: 2, runtime: onnx}
throughput:
  train_steps_per_s: 3.0
  rollout_steps_per_s: 60
  mean_length: 0.5
  source: "assumed for an unshared 2-core CPU, not measured there; on the shared dev machine at load 14 on 2 cores a 0.24M L1 trained at 0.29 steps/s (batch 32, 64 px, one thread) and its rollouts ran at 8-10 env steps/s per worker (2 workers)"
variants:
  - {name: minerva_0.54m, paper: 95.75, paper_note: "paper's LIBERO 0.54M L1; band +-1 pt"}
