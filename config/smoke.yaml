# Smoke settings: every rule at minimum size (what CI runs end to end, in a few minutes).
# Merged over config/config.yaml:  snakemake -j2 all --configfile config/smoke.yaml
study:
  conditions: [c0, c1, c2, f0, f0-shuffled, b1]
  seeds: [0]
  tasks: [0, 8]           # two tasks, so joint multi-task training and per-task files are exercised
data:
  demos_per_task: 2
  n_train: 1
  n_heldout: 1
fit:
  n_states: 1
sim:
  camera_size: 32
  max_steps: 10          # two policy queries per episode (open_loop_steps 8)
train:
  steps: 4
  batch_size: 1
  warmup_steps: 1
  log_every: 2
  checkpoint_every: 2
frame:
  angles: [0, 90]
  n_states: 1
  train:
    steps: 4
    batch_size: 1
    warmup_steps: 1
    log_every: 2
    checkpoint_every: 2
layout:
  conditions: [c0, f0]
  tasks: [0]
  shifts_cm: [0, 5]
knockout:
  conditions: [f0]
  seeds: [0]
