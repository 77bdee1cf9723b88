# Tabletop twin of robustness.yaml: tabletop has no perturbation suites, so the twin exercises the
# mechanism the audit relies on: one pooled 20-task checkpoint (0.54M L1, 50 demos per task, 12,000
# steps of batch 32) evaluated on the pooled set (baseline) and on each single-suite task set, its
# tasks mapped to the checkpoint's ids by instruction. The paired test must find no difference (the
# same rollouts under another task-set name). The paper's numbers are LIBERO-Plus's 0.54M column.
name: tabletop-robustness
tasks: tabletop
figure: "Sec. V-I, Table IV (tab:plus): pooled checkpoint on sub-suites, on tabletop"
seeds: [0]
baseline: pooled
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
  - {name: pooled, paper: 95.05, paper_note: "standard LIBERO"}
  - name: per_suite
    eval: {tasks: [tabletop_spatial, tabletop_object, tabletop_goal, tabletop_long]}
    paper: 96.7
    paper_note: "LIBERO-Plus language (= baseline)"
