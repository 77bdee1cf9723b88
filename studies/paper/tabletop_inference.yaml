# Tabletop twin of inference.yaml: one 0.54M flow checkpoint (50 demos per task, 12,000 steps of
# batch 32) evaluated with every strategy on all 50 init states of the 20 tabletop tasks (1,000
# rollouts per variant, the same rollouts for each, so the paired test applies). The paper's numbers
# are LIBERO's (25 episodes per task).
name: tabletop-inference
tasks: tabletop
figure: "Sec. V-E (sec:inference), inference-time strategy, on tabletop"
seeds: [0]
baseline: temporal_ensembling
model: minerva-0.5m
head: flow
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
  - {name: temporal_ensembling, paper: 96.3, paper_note: "horizon 1, 25 eps/task"}
  - {name: te_newest_first, eval: {ensemble_decay: -0.01}, paper: null}
  - {name: chunking_h1, eval: {strategy: chunking, horizon: 1}, paper: 94.1}
  - {name: chunking_h2, eval: {strategy: chunking, horizon: 2}, paper: null, paper_note: "h1-2 > h4 > h8"}
  - {name: chunking_h4, eval: {strategy: chunking, horizon: 4}, paper: null, paper_note: "h1-2 > h4 > h8"}
  - {name: chunking_h8, eval: {strategy: chunking, horizon: 8}, paper: null, paper_note: "h1-2 > h4 > h8"}
  - {name: bid_h1, eval: {strategy: bid, horizon: 1, candidates: 16}, paper: 95.0}
  - {name: rtc_h1, eval: {strategy: rtc, horizon: 1}, paper: 91.8}
  - {name: temperature_1.0, eval: {temperature: 1.0}, paper: null, paper_note: "0.85 is +0.2..+2.25 pts below 1M"}
