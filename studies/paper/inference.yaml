# Reproduces Sec. V-E, "Inference-time strategy": four execution strategies on the same 0.54M
# checkpoint (flow head: BID, RTC and the temperature need it), 25 episodes per task (the paper's
# screens; "the winner was re-confirmed at 50"). Every variant differs only in evaluation, so the plan
# trains once. The paper reports numbers at horizon 1 only; for the horizon sweep it states the order
# ("1-2 clearly beats 4, which beats 8"). Temperature: 0.85 (the sub-1M default) vs 1.0, "+0.2 to
# +2.25 points on every sub-1M model". te_newest_first reads "decay 0.01 per step of age" as
# weights falling with age (ensemble_decay -0.01; the default, ACT's, weights the oldest most).
name: paper-inference
tasks: libero
figure: "Sec. V-E (sec:inference), inference-time strategy"
seeds: [1000]
baseline: temporal_ensembling
model: minerva-0.5m
head: flow
train: {steps: 100000, batch_size: 128, lr: 1.0e-4, checkpoint_every: 5000}
eval: {episodes: 25, workers: 8}
throughput:
  train_steps_per_s: 14
  rollout_steps_per_s: 5
  mean_length: 0.55
  source: "training: the paper's ~2 h per 100k-step model on one GH200 / RTX 5080; rollouts: 0.2 s per step and worker (DESIGN.md: 40-80 ms per 256 px camera render under software EGL, two cameras, plus physics). Measured on the shared 2-core dev machine at load 9-13 (benchmarks/libero_rollout.py --resolution 256): 3.55 s per step, 16x slower"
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
