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
# Rollouts run on ONNX Runtime: 2.4x faster than PyTorch here, with the same outcomes (the 0.54M L1 at
# 12,000 steps, all 1,000 tabletop rollouts: 261 s against 639 s, 941 against 940 successes, 995
# identical, one flipped, McNemar p = 1.0).
eval: {episodes: 50, workers: 2, runtime: onnx}
throughput:
  train_steps_per_s: 3.1
  rollout_steps_per_s: 120
  mean_length: 0.55
  source: "measured on a 2-core AMD EPYC (Zen 5), 2026-12-19: the 0.54M flow trained at 3.1 steps/s of batch 32 (99.7 samples/s, one thread, a second training on the other core), and its ONNX rollouts ran at 119 env steps/s per core (temporal ensembling: 1,000 rollouts of 51.3 steps in 431 s, two workers on one core)"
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
