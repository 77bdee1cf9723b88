# Tabletop twin of libero_90.yaml: tabletop has 20 tasks, not 90, so the twin keeps the run's shape
# (the 1M architecture, one seed, no distillation, 10 episodes per task) on all 20 tabletop tasks.
# The shared-instruction id mapping LIBERO-90 needs is covered by the tests
# (tests/capfloor/test_evaluate.py, tasks sharing an instruction).
name: tabletop-libero-90
tasks: tabletop
figure: "Sec. V-H, LIBERO-90 extension (shape only, on tabletop)"
seeds: [0]
baseline: minerva_1m
model: minerva-1m
head: l1
train: {dataset: data/tabletop50, steps: 12000, batch_size: 32, lr: 1.0e-3, checkpoint_every: 2000}
demos: {episodes_per_task: 50}
# Rollouts run on ONNX Runtime: 2.4x faster than PyTorch here, with the same outcomes (the 0.54M L1 at
# 12,000 steps, all 1,000 tabletop rollouts: 261 s against 639 s, 941 against 940 successes, 995
# identical, one flipped, McNemar p = 1.0).
eval: {episodes: 10, workers: 2, runtime: onnx}
throughput:
  train_steps_per_s: 2.0
  rollout_steps_per_s: 50
  mean_length: 0.5
  source: "assumed for an unshared 2-core CPU, not measured there; on the shared dev machine at load 14 on 2 cores a 0.24M L1 trained at 0.29 steps/s (batch 32, 64 px, one thread) and its rollouts ran at 8-10 env steps/s per worker (2 workers)"
variants:
  - {name: minerva_1m, paper: 94.6, paper_note: "LIBERO-90, 89 tasks"}
