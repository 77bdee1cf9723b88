# A LIBERO floor decided on a 2-core CPU, in the real simulator, from scripted demos to the report in
# one command: `capfloor search --study studies/libero_cpu.yaml` (needs `pip install -e '.[libero]'`).
# Sized for 2.5 hours on the 2-core AVX2 EPYC the project runs on; measured runs are in
# docs/results.md. The full run with LIBERO's own rendering took 3 h 47 min (not idle; 66% of it
# rollouts). Without MSAA and with the search's skipped extensions, a clean-clone run took 2 h 22 min
# (8,498 s, demos included; 2026-12-25): floor 0.122M, capacity-bound, 8 trainings, 330 rollouts.
# Why each choice (measured there, 2026-12-24):
#
# - Suite: LIBERO-Object, 10 tasks, one scene layout with the object to pick named by the instruction
#   (the scripted expert solves 500 of its 500 evaluation inits). A 40-task cut would need 4x the
#   demos and rollouts per decision.
# - Resolution: the cameras render at 64 px (demos.resolution), the policy resizes to 72 and crops 64,
#   as the tabletop quick study does; no 128 px frame is rendered and thrown away.
# - Rendering: libero_object_noaa, LIBERO-Object with the cameras' multisampling off. On llvmpipe MSAA
#   is 40% of a render and a render 82% of a step; its frames differ from LIBERO's (15% of the pixel
#   values, by 3 levels on average), so the demos are recorded the same way. The two ends below were
#   measured with MSAA on.
# - Demos: 10 per task, recorded by the scripted expert in per-task parts on both cores (100 demos in
#   17 minutes; a recording cut off resumes from its finished tasks).
# - Budget and target: 2,000 steps of batch 32, lr 1e-3 (the quick study's recipe, 1.3x its steps).
#   Both ends measured first at that budget, 50 rollouts each (5 inits x 10 tasks): the 0.54M scored
#   94% [83.8, 97.9], and a 0.034M (3.5% above the 0.033M anchor) 22% [12.8, 35.2]. The target,
#   60% with a zone of +-10 points, lies 34 points below the one and 38 above the other.
# - Evaluation: 10 rollouts per batch (one init per task), at most 5 inits (50 rollouts), on two
#   simulator workers. Rollouts are the cost: 0.16 s per control step on one core, 82% of it the two
#   cameras' software rendering (llvmpipe), so a failing size's 280-step rollouts take 45 s each.
# - Decision: sizes are decided on training seeds, as in the quick study; the budget check is on.
name: libero_cpu
tasks: libero_object_noaa
target: 0.6
space:
  base: minerva-0.5m
  width: [0.1, 1.0]         # 0.033M .. 0.54M parameters
  anchors: [0.1, 1.0]       # both ends first: the transition must lie between them
  overrides: {head: l1}
train:
  dataset: data/libero_object_noaa_64   # recorded by the scripted expert on first use (see demos)
  steps: 2000
  batch_size: 32
  lr: 1.0e-3
  checkpoint_every: 500
demos:
  episodes_per_task: 10
  resolution: 64
  workers: 2
eval:
  batch_inits: 1            # 10 rollouts (one per task) per batch
  max_inits: 5
  workers: 2
decision:
  indifference: 0.1
  alpha: 0.02
  beta: 0.1
  seeds: 2
  max_seeds: 3
  resolution: 2.0
  max_trainings: 10
  budget_check: 2.0         # the largest failure below the floor retrained at 2x the steps
seed: 0
