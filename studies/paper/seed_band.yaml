# Reproduces the seed band of Table II (tab:ablations) and Sec. V-C, "What survives seed averaging":
# three training seeds of one configuration; the paper's band is +-1 point (baseline 94.60..96.75 over
# 3 seeds at 1M; the 0.54M scored 95.05 with flow matching, Table I). Here: 3 seeds of the 0.54M with
# the head the paper ships (L1), on the four standard suites pooled (40 tasks, 2,000 rollouts each).
name: paper-seed-band
tasks: libero
figure: "Table II (tab:ablations) seed band; Sec. V-C"
seeds: [1000, 1001, 1002]
baseline: minerva_0.54m
model: minerva-0.5m
head: l1
train: {steps: 100000, batch_size: 128, lr: 1.0e-4, checkpoint_every: 5000}
eval: {episodes: 50, workers: 8}
throughput:
  train_steps_per_s: 14
  rollout_steps_per_s: 5
  mean_length: 0.55
  source: "training: the paper's ~2 h per 100k-step model on one GH200 / RTX 5080; rollouts: 0.2 s per step and worker (DESIGN.md: 40-80 ms per 256 px camera render under software EGL, two cameras, plus physics). Measured on the shared 2-core dev machine at load 9-13 (benchmarks/libero_rollout.py --resolution 256): 3.55 s per step, 16x slower"
variants:
  - {name: minerva_0.54m, paper: 95.75, paper_note: "0.54M L1, one seed (flow: 95.05); band +-1 pt at 1M"}
