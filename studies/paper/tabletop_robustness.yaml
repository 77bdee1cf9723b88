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
# Rollouts run on ONNX Runtime: 5.8x faster than PyTorch here (1,000 tabletop rollouts in 198 s against
# 1,157 s, one worker), with the same success rate (743 vs 742 of 1,000, McNemar p = 1.0).
eval: {episodes: 50, workers: 2, runtime: onnx}
throughput:
  train_steps_per_s: 3.0
  rollout_steps_per_s: 60
  mean_length: 0.5
  source: "assumed for an unshared 2-core CPU, not measured there; on the shared dev machine at load 14 on 2 cores a 0.24M L1 trained at 0.29 steps/s (batch 32, 64 px, one thread) and its rollouts ran at 8-10 env steps/s per worker (2 workers)"
variants:
  - {name: pooled, paper: 95.05, paper_note: "standard LIBERO"}
  - name: per_suite
    eval: {tasks: [tabletop_spatial, tabletop_object, tabletop_goal, tabletop_long]}
    paper: 96.7
    paper_note: "LIBERO-Plus language (= baseline)"
