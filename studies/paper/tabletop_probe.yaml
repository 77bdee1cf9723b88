# Tabletop twin of probe.yaml: one 0.54M L1 checkpoint at the budget where it reaches ~95% on tabletop
# (50 demos per task, 12,000 steps of batch 32), evaluated on all 50 init states with the true ids and
# with the ids rotated / forced to each suite's first task / randomly permuted within each suite. The
# chance level: a suite's tasks share a scene family, so a rotated id asks for another task of the
# same suite; with 5 tasks per suite the "1-in-5" prediction of "first" is 20%.
name: tabletop-probe
tasks: tabletop
figure: "Sec. V-G (sec:probe), permutation probe, on tabletop"
seeds: [0]
baseline: true_ids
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
  mean_length: 0.7
  source: "assumed for an unshared 2-core CPU, not measured there; on the shared dev machine at load 14 on 2 cores a 0.24M L1 trained at 0.29 steps/s (batch 32, 64 px, one thread) and its rollouts ran at 8-10 env steps/s per worker (2 workers)"
variants:
  - {name: true_ids, paper: 96.75, paper_note: "LIBERO 1M"}
  - {name: rotate, eval: {permute_tasks: rotate}, paper: 6.5}
  - {name: first, eval: {permute_tasks: first}, paper: 16.2}
  - {name: random_perm, eval: {permute_tasks: 0}, paper: null}
