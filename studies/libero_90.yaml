# LIBERO-90 (the paper's "Beyond 40 tasks" extension): 90 tasks with only 74 distinct instruction
# strings, so tasks sharing an instruction share a task id (the policy's n_tasks is 74). The paper
# trains the 1M architecture (0.995M) without distillation and evaluates 10 episodes per task: 94.6%
# over 89 tasks (one task has no demonstrations). lerobot/libero holds only the four standard suites:
# point train.dataset at a LeRobot v3 conversion of LIBERO-90's 3,959 demos (views image / wrist_image
# or image2, 8-D state, 7-D action, task strings as in LIBERO).
name: libero_90
tasks: libero_90
target: 0.9
space:
  base: minerva-1m          # width 1.0 = the paper's LIBERO-90 model
  width: [0.2, 2.0]
  overrides: {head: l1}
train:
  dataset: data/libero_90   # must exist (no scripted demos for LIBERO)
  steps: 100000
  batch_size: 128
  lr: 1.0e-4
  checkpoint_every: 5000
eval:
  batch_inits: 2            # 180 rollouts per batch
  max_inits: 10             # the paper's 10 episodes per task (900 rollouts)
  workers: 8
decision:
  indifference: 0.02        # 900 rollouts cannot resolve a finer zone
  seeds: 3
  resolution: 1.25
  # Every training of the study: the bracket leaves what its budget check may still need, at most 5
  # (3 seeds at 2x the steps, then the failure's 2 missing seeds): it starts a new candidate only up
  # to its 12th training, as with the earlier max_trainings: 12, which counted the bracket alone.
  max_trainings: 17
seed: 1090
