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
# Rollouts run on ONNX Runtime: 2.4x faster than PyTorch here, with the same outcomes (the 0.54M L1 at
# 12,000 steps, all 1,000 tabletop rollouts: 261 s against 639 s, 941 against 940 successes, 995
# identical, one flipped, McNemar p = 1.0).
eval: {episodes: 50, workers: 2, runtime: onnx}
throughput:
  train_steps_per_s: 3.2
  rollout_steps_per_s: 180
  mean_length: 0.85
  source: "measured on a 2-core AMD EPYC (Zen 5), 2026-12-19: the 0.54M L1 trained at 3.2 steps/s of batch 32 (101.6 samples/s, one thread, a second training on the other core), and its ONNX rollouts ran at 179 env steps/s per core (1,000 rollouts of 46.7 steps in 261 s, two workers on one core); a permuted id fails, so its episodes run to the limit (rotate: 95.7 of 97.5 steps on average)"
variants:
  - {name: true_ids, paper: 96.75, paper_note: "LIBERO 1M"}
  - {name: rotate, eval: {permute_tasks: rotate}, paper: 6.5}
  - {name: first, eval: {permute_tasks: first}, paper: 16.2}
  - {name: random_perm, eval: {permute_tasks: 0}, paper: null}
