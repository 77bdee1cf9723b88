# Reproduces Sec. V-H, "Beyond 40 tasks: LIBERO-90": the 1M architecture (0.995M), one seed, no
# distillation, 10 episodes per task: 94.6% over 89 tasks (one task has no demos; it is left out and
# named in eval.json's left_out). 90 tasks share 74 instruction ids (the embedding has 74 rows).
# lerobot/libero holds only the four standard suites: point train.dataset at a LeRobot v3 conversion
# of LIBERO-90's 3,959 demos. The paper's head is not stated for this run; L1 (the shipped head).
name: paper-libero-90
tasks: libero_90
figure: "Sec. V-H, LIBERO-90 extension"
seeds: [1000]
baseline: minerva_1m
model: minerva-1m
head: l1
train: {dataset: data/libero_90, steps: 100000, batch_size: 128, lr: 1.0e-4, checkpoint_every: 5000}
eval: {episodes: 10, workers: 8}
throughput:
  train_steps_per_s: 14
  rollout_steps_per_s: 5
  mean_length: 0.55
  source: "training: the paper's ~2 h per 100k-step model on one GH200 / RTX 5080; rollouts: 0.2 s per step and worker (DESIGN.md: 40-80 ms per 256 px camera render under software EGL, two cameras, plus physics). Measured on the shared 2-core dev machine at load 9-13 (benchmarks/libero_rollout.py --resolution 256): 3.55 s per step, 16x slower"
variants:
  - {name: minerva_1m, paper: 94.6, paper_note: "89 tasks, 10 eps/task, n=1"}
