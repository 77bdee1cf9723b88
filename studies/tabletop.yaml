# The embedded quick study: `capfloor search` with no arguments. Sized for a 2-core CPU: small
# trainings, small evaluation batches, a coarse bracket, one extra seed, a budget check at 2x the
# steps. At this budget (1,500 steps of batch 32, 20 demos per task) the 0.54M preset scored 60% over
# the 20 tasks and the 0.034M 0% (20 rollouts each, task-set version 2), so the quick target is 30%;
# the paper's 95% needs a GPU-scale budget (studies/libero.yaml). make demo took 22-39 minutes on a
# 2-core AMD EPYC (Zen 5), 9 trainings, floor 0.357M, budget-bound (docs/results.md).
name: tabletop
tasks: tabletop
target: 0.3
space:
  base: minerva-0.5m
  width: [0.1, 1.0]         # 0.034M .. 0.54M parameters (CNN widths in multiples of 8)
  anchors: [0.1, 1.0]       # both ends first: the transition must lie between them
  overrides: {head: l1}
  # No decoupled knobs here. head_width would pay off in parameters (the l1 head is 46% of the 0.54M
  # and 54% of the 0.11M), keypoints would not (half the keypoints saves 1.3%); but the multi-knob
  # phase costs a training and a confirmation seed per passing proposal, and this quick study's
  # trainings go to the bracket and the budget check within its time target. studies/libero.yaml
  # searches head_width.
train:
  dataset: data/tabletop    # recorded by the scripted expert on first use (see demos)
  steps: 1500
  batch_size: 32
  lr: 1.0e-3
  checkpoint_every: 500
demos:
  episodes_per_task: 20
eval:
  batch_inits: 1            # 20 rollouts (one per task) per batch
  max_inits: 5
  workers: 2
decision:
  indifference: 0.1         # SPRT tells 20% from 40%: a few batches of 20 rollouts decide
  seeds: 2
  resolution: 2.0
  # Every training of the study, the budget check's included. The bracket (it closes in 6: 2 anchors,
  # 2 cuts, 2 seeds) leaves what the check may still need, at most 3 (2 seeds at 3,000 steps, then the
  # failure's second seed at 1,500 when it passes): it starts a new candidate only up to its 7th
  # training, as with the earlier max_trainings: 7, which counted the bracket alone.
  max_trainings: 10
  # Is the floor a property of the size or of these 1,500 steps? The largest failure below it is
  # retrained at 3,000 steps (same seeds protocol). Cost on an idle 2-core AMD EPYC (Zen 5): the
  # 0.236M's two 3,000-step retrainings with their 20 and 100 rollouts took 5.1 and 5.3 min (its
  # 1,500-step trainings 2.7 and 2.9 min); it passed both (80%, 65%), so the floor was budget-bound.
  # On the slower 2-core Xeon of earlier runs each took ~2.5x that.
  budget_check: 2.0
  budget_doublings: 0       # 1: search the bracket again at 3,000 steps when budget-bound (~+30 min)
seed: 0
