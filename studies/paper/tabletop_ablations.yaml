# Tabletop twin of ablations.yaml, sized for a 2-core CPU: the 0.54M (flow) instead of the 1M, the 20
# tabletop tasks, 50 demos per task, 12,000 steps of batch 32 (the budget at which the 0.54M L1
# reached 95.6% on tabletop). Starved vision: 0.29M -> 0.075M at 0.535M total (the paper's ratio,
# 0.13/0.49, of the 1M). No teacher: distillation is one row, from a MINERVA-1M trained once. The
# paper's numbers are LIBERO's, printed for the shape of the result, not as a target.
# Measured here, 2026-12-20 (chunk part, one seed each, 1,000 ONNX rollouts per row): chunk 16 86.7%
# [84.5, 88.7], chunk 8 90.9% [89.0, 92.5] (paired +4.2 [2.0, 6.4], McNemar p = 2.9e-4), chunk 32
# 91.9% [90.0, 93.4] (+5.2 [2.9, 7.5], p = 1.8e-5).
name: tabletop-ablations
tasks: tabletop
figure: "Table II (tab:ablations), on tabletop"
seeds: [0, 1, 2]
baseline: baseline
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
  - {name: baseline, paper: 95.63, paper_note: "LIBERO 1M, chunk 16, flow, n=3"}
  - {name: chunk_8, model_overrides: {chunk_size: 8}, paper: 92.47, paper_note: "n=3"}
  - {name: chunk_32, model_overrides: {chunk_size: 32}, paper: 93.43, paper_note: "n=3"}
  - {name: starved_vision, scale: {vision: 0.4, head: 1.6}, paper: 94.22, paper_note: "n=3"}
  - {name: l1_head, head: l1, paper: 95.97, paper_note: "n=3"}
  - {name: concat_conditioning, model_overrides: {conditioning: concat}, seeds: [0], paper: -0.40, paper_note: "delta, n=1"}
  - {name: film_conditioning, model_overrides: {conditioning: film}, seeds: [0], paper: -0.10, paper_note: "delta, n=1"}
  - {name: attention_head, model_overrides: {token_mixer: attention}, seeds: [0], paper: 0.05, paper_note: "delta, n=1"}
  - {name: per_block_adaln, model_overrides: {adaln: per_block}, seeds: [0], paper: null}
  - {name: no_progress_head, model_overrides: {progress_head: false}, seeds: [0], paper: null}
  - {name: teacher_1m, model: minerva-1m, seeds: [0], compare: false}
  - {name: distilled, teacher: variant:teacher_1m, seeds: [0], paper: -0.10, paper_note: "paper: no distillation is +0.10, n=1"}
