# CPU study: the paper's protocol at its own episode counts on one 2-core CPU machine,
# with the tiny random-init host and scripted demonstrations (nothing downloaded). docs/results.md
# has its measured results beside the paper's. Merged over config/config.yaml:
#   snakemake -j2 all --configfile config/cpu-study.yaml
# Paper sizes: 35 training demos and 10 held-out initial states per task; 6 conditions x 3 seeds x
# tasks 0/4/8 x 10 held-out = 90 paired episodes per condition (540 in all); the frame diagnostic at
# 3 policies x 3 angles x 10 training states (90); the layout shift at 20 episodes per condition
# and shift (tasks 0 and 4 x 10 held-out states; 240). Beyond the paper: the fit check on 3 own
# training states per (condition, seed, task), and the default's gate knockout (seed 0: 30 paired
# episodes per mode; all three seeds would triple its 332 s of job time).
data:
  demos_per_task: 45      # 35 train + 10 held out
  n_train: 35
  n_heldout: 10

# The paper's policy inputs (Sec. 2, Table 1): 7 previous actions, no input-projection bias.
policy:
  prev_action_steps: 7
  input_proj_bias: false

# Chosen from the training curves and the fit check of a probe on this data (c2, seed 0; docs/design.md,
# "Training budgets"), not from held-out rates: at 2,400 steps L1 0.018 and still falling, own
# training states 8/9; at 4,800 L1 0.013, 9/9, at 1.6x the training time (training is 45% of the
# study's job time). 3,000 is the paper's step count (at batch 16, not 32).
train:
  steps: 3000
  batch_size: 16
  lr: 0.003
  warmup_steps: 40
  log_every: 100
  checkpoint_every: 400

fit:
  n_states: 3

frame:
  n_states: 10
