# The paper's protocol on the four standard LIBERO suites (40 tasks pooled), target 95%.
# Each trial trains 100k steps at batch 128 (AdamW 1e-4, cosine; the paper: 90-120k) and is evaluated
# on all 40 tasks in batches of 5 init states (200 rollouts) up to the full 50 per task (2,000 rollouts).
name: libero
tasks: libero
target: 0.95
space:
  base: minerva-0.5m        # width 1.0 = MINERVA-0.5M (0.54M); 0.23 ~ 0.09M, 1.35 = 0.84M, 1.5 ~ 0.99M
  width: [0.2, 2.0]
  overrides: {head: l1}     # the configuration the paper ships (flow matching shows no advantage)
  # The head's width on top of the width, searched after the uniform floor (capfloor/search/multiknob.py):
  # the l1 head is 46% of the 0.54M, and the paper finds starved vision costs success at equal total,
  # so a lighter head is where a split smaller than the uniform floor may pass (0.4 cuts the head's
  # parameters ~4x). Keypoints are left to the width: half of them saves 1.3% of the parameters.
  head_width: [0.4, 1.0]
train:
  steps: 100000
  batch_size: 128
  lr: 1.0e-4
  checkpoint_every: 5000
eval:
  batch_inits: 5
  max_inits: 50
  workers: 8
decision:
  indifference: 0.01
  seeds: 3
  # The paper curve is flat at 95% (about 0.6 points a 1.25x step, seeds 1 point apart): a 1.25x
  # bracket is decided on noise (right in 69% of benchmarks/search_efficiency.py's paper protocol),
  # a 2x one in 99.5% (docs/results.md). The head_width phase still probes 1.25x below the floor.
  resolution: 2.0
  multiknob_step: 1.25
  # Every training of the study: the bracket leaves what its budget check may still need, at most 5
  # (3 seeds at 2x the steps, then the failure's 2 missing seeds; its own confirmation seeds count
  # towards them), and the head_width phase gets what is left (benchmarks/search_efficiency.py's
  # capfloor_multiknob: median 14, at most 16, at this bracket and probe step too).
  max_trainings: 16
seed: 1000
