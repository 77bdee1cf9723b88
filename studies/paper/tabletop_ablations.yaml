# Tabletop twin of ablations.yaml, sized for a 2-core CPU: the 0.54M (flow) instead of the 1M, the 20
# tabletop tasks, 50 demos per task, 12,000 steps of batch 32 (the budget at which the 0.54M L1
# reached 95.6% on tabletop). Starved vision: 0.29M -> 0.075M at 0.535M total (the paper's ratio,
# 0.13/0.49, of the 1M). No teacher: distillation is one row, from a MINERVA-1M trained once. The
# paper's numbers are LIBERO's, printed for the shape of the result, not as a target.
name: tabletop-ablations
tasks: tabletop
figure: "Table II (tab:ablations), on tabletop"
seeds: [0, 1, 2]
baseline: baseline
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
