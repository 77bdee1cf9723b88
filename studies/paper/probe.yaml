# Reproduces Sec. V-G (sec:probe), the permutation probe: one 1M checkpoint, all weights fixed, only
# the task-id mapping rewritten at evaluation (capfloor eval --permute-tasks). The paper: 96.75% with
# the true ids, 6.5% with every task's id rotated within its suite, 16.2% with every task forced to
# its suite's task-0 id ("first"; Spatial/Goal/Long fall to the 1-in-10 prediction, Object keeps
# 22-36%). The paper reports no random permutation; random_perm (seed 0) is offered beside them.
name: paper-probe
tasks: libero
figure: "Sec. V-G (sec:probe), permutation probe"
seeds: [1000]
baseline: true_ids
model: minerva-1m
head: flow
train: {steps: 100000, batch_size: 128, lr: 1.0e-4, checkpoint_every: 5000}
eval: {episodes: 50, workers: 8}
throughput:
  train_steps_per_s: 14
  rollout_steps_per_s: 5
  mean_length: 0.7
  source: "training: the paper's ~2 h per 100k-step model on one GH200 / RTX 5080; rollouts: 0.2 s per step and worker (DESIGN.md: 40-80 ms per 256 px camera render under software EGL, two cameras, plus physics). Measured on the shared 2-core dev machine at load 9-13 (benchmarks/libero_rollout.py --resolution 256): 3.55 s per step, 16x slower (probed rollouts mostly fail and run to max_steps)"
variants:
  - {name: true_ids, paper: 96.75}
  - {name: rotate, eval: {permute_tasks: rotate}, paper: 6.5}
  - {name: first, eval: {permute_tasks: first}, paper: 16.2, paper_note: "every task -> its suite's task-0 id"}
  - {name: random_perm, eval: {permute_tasks: 0}, paper: null}
