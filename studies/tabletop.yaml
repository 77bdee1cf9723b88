# The embedded quick study: `capfloor search` with no arguments. Sized for a 2-core CPU: small
# trainings, small evaluation batches, a coarse bracket, sizes decided on training seeds. At this
# budget (1,500 steps of batch 32, lr 2e-3, 20 demos per task) the 0.54M preset scored 66% over the
# 20 tasks and the 0.034M 0% and 1% (two seeds; 100 rollouts each, task-set version 2), so the
# quick target is 30%; the paper's 95% needs a GPU-scale budget (studies/libero.yaml).
# lr 2e-3, not 1e-3: at equal steps the seeds agree more and score higher (4 seeds x 100 rollouts,
# benchmarks/seed_spread.py, docs/results.md "A recipe whose seeds agree"). Measured runs: docs/results.md.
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
  lr: 2.0e-3
  checkpoint_every: 500
demos:
  episodes_per_task: 20
eval:
  batch_inits: 1            # 20 rollouts (one per task) per batch
  max_inits: 5
  workers: 2
decision:
  indifference: 0.1         # the seed test tells a seed mean of 20% from 40%
  # A size is decided on its training seeds (capfloor.search.statistics.SeedTest): at this budget and
  # lr 1e-3 two seeds of one size differed by up to 28 points (between-seed SD ~0.12, the default
  # seed_sd at 1,500 steps); at lr 2e-3 four seeds of the 0.236M and of the 0.357M spread by 6 points
  # (SD 0.06 with the rollouts' noise, 0.04 without). The test keeps the default 0.12, which errs on
  # the safe side, and narrows it with the study's own seeds. A clear size is decided on one seed, the
  # floor on at least 2, and a size the seeds cannot decide gets up to 4. Its error rates: a size whose seed mean is 20% or less passes with
  # probability <= alpha, one at 40% or more fails with <= beta (a failed good size costs one step up
  # the bracket; a passed bad one is a wrong floor). On the oracle with that noise
  # (benchmarks/search_efficiency.py, capfloor_seeds.*) this names a right floor in ~92% of searches.
  alpha: 0.02
  beta: 0.1
  seeds: 2
  max_seeds: 4
  resolution: 2.0
  max_trainings: 12         # every training of the study; the median search uses 9
  # The budget check (retrain the largest failure at 2x the steps: is the floor the size's or the
  # budget's?) is off here: its two 3,000-step trainings would push make demo past 40 minutes on two
  # cores. budget_check: 2.0 turns it on (the floor's kind is then capacity- or budget-bound).
  budget_check: 0
  budget_doublings: 0
seed: 0
