# CPU study (issue 22): the paper's protocol at its own episode counts on one 2-core CPU machine,
# with the tiny random-init host and scripted demonstrations (nothing downloaded). docs/cpu-study.md
# has its measured results beside the paper's. Merged over config/config.yaml:
#   snakemake -j2 all --configfile config/cpu-study.yaml
# Paper sizes: 35 training demos and 10 held-out initial states per task; 6 conditions x 3 seeds x
# tasks 0/4/8 x 10 held-out = 90 paired episodes per condition (540 in all); the frame diagnostic at
# 3 policies x 3 angles x 10 training states (90); the layout shift at 20 episodes per condition
# and shift (tasks 0 and 4 x 10 held-out states; 240). Beyond the paper: the fit check on 3 own
# training states per (condition, seed, task), and the gate knockout on all three seeds.
data:
  demos_per_task: 45      # 35 train + 10 held out
  n_train: 35
  n_heldout: 10

# Chosen from the training curves and the fit check of a probe on this data (docs/cpu-study.md,
# "The training budget"), not from held-out rates.
train:
  steps: 2400
  batch_size: 16
  lr: 0.003
  warmup_steps: 40
  log_every: 100
  checkpoint_every: 400

fit:
  n_states: 3

frame:
  n_states: 10

knockout:
  conditions: [f0, f0-shuffled]
  seeds: [0, 1, 2]
  modes: [zero, shuffle]
