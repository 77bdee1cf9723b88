# Reproduces Table II (tab:ablations), "Ablations at the 1M scale": each row re-trained and evaluated
# on all 40 tasks (2,000 rollouts). Top rows: three seeds (the paper: avg +- sd, n=3); bottom rows: one
# seed (1000), the paper's single-run deltas. The 1M baseline is distilled (the table's "no
# distillation" row is a change from it); the paper does not name its teacher, this file distils from
# a MINERVA-5M trained once (seed 1000). Rows the issue asks for that the paper reports no number for
# (per-block AdaLN, no progress head) have paper: null.
name: paper-ablations
tasks: libero
figure: "Table II (tab:ablations), Sec. V-C/V-D"
seeds: [1000, 1001, 1002]
baseline: baseline
model: minerva-1m
head: flow
teacher: variant:teacher_5m
train: {steps: 100000, batch_size: 128, lr: 1.0e-4, checkpoint_every: 5000}
eval: {episodes: 50, workers: 8}
throughput:
  train_steps_per_s: 14
  rollout_steps_per_s: 5
  mean_length: 0.55
  source: "training: the paper's ~2 h per 100k-step model on one GH200 / RTX 5080; rollouts: 0.2 s per step and worker (DESIGN.md: 40-80 ms per 256 px camera render under software EGL, two cameras, plus physics). Measured on the shared 2-core dev machine at load 9-13 (benchmarks/libero_rollout.py --resolution 256): 3.55 s per step, 16x slower"
variants:
  # distillation needs the teacher's chunk length: one teacher per chunk length
  - {name: teacher_5m, model: minerva-5m, teacher: none, seeds: [1000], compare: false}
  - {name: teacher_5m_chunk8, model: minerva-5m, model_overrides: {chunk_size: 8}, teacher: none, seeds: [1000], compare: false}
  - {name: teacher_5m_chunk32, model: minerva-5m, model_overrides: {chunk_size: 32}, teacher: none, seeds: [1000], compare: false}
  - {name: baseline, paper: 95.63, paper_note: "chunk 16, flow; avg of 3 seeds, sd 1.08"}
  - {name: chunk_8, model_overrides: {chunk_size: 8}, teacher: "variant:teacher_5m_chunk8", paper: 92.47, paper_note: "n=3, delta -3.16"}
  - {name: chunk_32, model_overrides: {chunk_size: 32}, teacher: "variant:teacher_5m_chunk32", paper: 93.43, paper_note: "n=3, delta -2.20"}
  # vision 0.48M -> 0.127M at 0.995M total (scale_config vision 0.44, head 1.4; the paper: 0.49 -> 0.13M)
  - {name: starved_vision, scale: {vision: 0.44, head: 1.4}, paper: 94.22, paper_note: "n=3, delta -1.41"}
  - {name: l1_head, head: l1, paper: 95.97, paper_note: "n=3, delta +0.34"}
  - {name: concat_conditioning, model_overrides: {conditioning: concat}, seeds: [1000], paper: -0.40, paper_note: "delta, n=1"}
  - {name: film_conditioning, model_overrides: {conditioning: film}, seeds: [1000], paper: -0.10, paper_note: "delta, n=1"}
  - {name: no_distillation, teacher: none, seeds: [1000], paper: 0.10, paper_note: "delta, n=1"}
  - {name: attention_head, model_overrides: {token_mixer: attention}, seeds: [1000], paper: 0.05, paper_note: "delta, n=1, +26% params"}
  - {name: per_block_adaln, model_overrides: {adaln: per_block}, seeds: [1000], paper: null}
  - {name: no_progress_head, model_overrides: {progress_head: false}, seeds: [1000], paper: null}
