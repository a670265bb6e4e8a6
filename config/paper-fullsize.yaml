# The paper profile at full size on a CPU machine, with a tiny budget (tests/workflow/test_workflow_paper_full_size.py).
# Merged over config/paper.yaml, which is merged over config/config.yaml. Every size stays the paper's:
# the real Qwen3.5-0.8B architecture (random weights, from a local checkpoint folder laid out as a
# download), bfloat16, 128 px cameras through the real vision tower (768-d per camera), LoRA on the
# real modules, 7 previous actions, official-layout LIBERO-Spatial demonstrations. Only the budget
# shrinks: 2 demonstrations of two tasks, one seed, 2 optimizer steps at batch 2, 4 rollout steps.
#
#   geocond checkpoint --arch qwen3.5-0.8b --out models/qwen3.5-0.8b-random
#   geocond demos --layout official --task 0 --n 2 --camera-size 128 \
#       --out data/libero_spatial_scripted/pick_up_the_black_bowl_between_the_plate_and_the_ramekin_and_place_it_on_the_plate_demo.hdf5
#   geocond demos --layout official --task 8 --n 2 --camera-size 128 \
#       --out data/libero_spatial_scripted/pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate_demo.hdf5
#   snakemake -j1 all --configfile config/paper.yaml config/paper-fullsize.yaml
study:
  seeds: [0]
  tasks: [0, 8]
data:
  official_dir: data/libero_spatial_scripted   # scripted-expert demos written as LIBERO's official files
  official_lock: data/libero_spatial_scripted.lock.json  # not the real data's lock
  demos_per_task: 2       # what the commands above write (the official source reads what is there)
  n_train: 2
  n_heldout: 1
sim:
  max_steps: 4
backbone:
  source: models/qwen3.5-0.8b-random
train:
  steps: 2
  batch_size: 2
  warmup_steps: 1
  log_every: 1
  checkpoint_every: 1
  threads: 1
evaluate:
  threads: 1
frame:
  angles: [0, 90]
  n_states: 1
  train:
    steps: 2
    batch_size: 2
    warmup_steps: 1
    log_every: 1
    checkpoint_every: 1
    threads: 1
layout:
  conditions: [c0, f0]
  tasks: [0]
  shifts_cm: [0, 5]
knockout:
  conditions: [f0]
  seeds: [0]
  modes: [zero, shuffle]
device: cpu
resources:
  gpu: 0
  train_mem_mb: 6000
  evaluate_mem_mb: 4000
