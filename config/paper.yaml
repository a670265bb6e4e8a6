# Paper profile (Sec. 2 "Protocol"): the real Qwen3.5-0.8B, the official LIBERO-Spatial demos,
# 3,000 steps at batch 32, 3 seeds x 3 tasks x 10 held-out initial states, on GPUs.
# Merged over config/config.yaml:
#   snakemake -j4 all --configfile config/paper.yaml                       (one machine)
#   snakemake all --configfile config/paper.yaml --workflow-profile profiles/slurm   (SLURM)
# Edit the two local paths first; nothing is downloaded.
data:
  source: official
  official_dir: data/libero_spatial   # the 10 *_demo.hdf5 files of LIBERO-Spatial
  n_train: 35
  n_heldout: 10
sim:
  camera_size: 128
  max_steps: 220
backbone:
  source: models/Qwen3.5-0.8B         # local folder with config.json, safetensors, tokenizer
  dtype: bfloat16
# Sec. 2 feeds "previous actions" (plural); 7 of them, with no input-projection bias, give Table 1's
# trainable-parameter counts exactly (c0 = 6,215,224). The default profile keeps 1, with bias.
# open_loop_steps: 8 (the whole chunk per query) comes from config/config.yaml.
policy:
  prev_action_steps: 7
  input_proj_bias: false
train:
  steps: 3000
  batch_size: 32
  lr: 0.0003
  warmup_steps: 100
  log_every: 50
  checkpoint_every: 500
  threads: 4
evaluate:
  threads: 2
frame:
  n_states: 10
  train:
    steps: 3000
    batch_size: 32
    lr: 0.0003
    warmup_steps: 100
    log_every: 50
    checkpoint_every: 500
    threads: 4
resources:
  gpu: 1
  train_mem_mb: 32000
  evaluate_mem_mb: 16000
