# Embedded default profile: the whole study on a 2-core CPU machine with nothing downloaded.
# Demonstrations come from the scripted expert in the real LIBERO-Spatial simulator; the host is a
# tiny random-init model of the Qwen3.5 classes. Only sizes shrink (see README, "Profiles").
# Every key is described in workflow/schemas/config.schema.yaml.

study:
  conditions: [c0, c1, c2, f0, f0-shuffled, b1]
  seeds: [0, 1, 2]
  tasks: [0, 4, 8]

data:
  source: scripted        # scripted (geocond demos) | official (LIBERO-Spatial HDF5 in official_dir)
  official_dir: null
  official_lock: config/official-demos.lock.json  # pins the official files at their first verification
  demos_per_task: 6       # scripted demonstrations generated per task
  n_train: 4              # training demonstrations per task (paper: 35)
  n_heldout: 2            # held-out initial states per task (paper: 10)
  split_seed: 0

sim:
  camera_size: 32
  multisample: false
  reflections: false
  render_max_faces: 2000  # visual meshes decimated to this for rendering only (docs/benchmarks.md); null: full
  settle_steps: 10
  max_steps: 220          # openvla-oft's libero_spatial limit; the longest scripted demo takes 179
  hard_reset: false

backbone:
  source: tiny            # shipped random-init architecture, or a local checkpoint folder
  seed: 0
  dtype: float32

policy:                   # geocond.model.configuration_geocond.GeocondConfig fields shared by every condition
  open_loop_steps: 8      # the whole K=8 chunk executed per query, as openvla-oft on LIBERO

train:
  steps: 800
  batch_size: 16
  lr: 0.003
  warmup_steps: 20
  log_every: 50
  checkpoint_every: 400
  threads: 1

# Per-condition overrides of the policy/train sections: changing one reruns only that condition.
condition_overrides: {}

evaluate:
  threads: 1

# Closed-loop fit check (beyond the paper): every (condition, seed) policy also rolled out from its own
# training initial states, to tell "cannot fit" from "cannot generalise" when a held-out rate is low.
fit:
  n_states: 1             # training initial states per (condition, seed, task)

frame:
  task: 0
  policies: [state-abs, state-rel, state-abs-mlp]
  angles: [0, 45, 90]
  n_states: 2             # training initial states per angle (paper: 10)
  seed: 0
  policy:                 # the state policies' own policy section (not the study's `policy`)
    open_loop_steps: 8    # the whole chunk per query, as the study's policies
  # Chosen from the state policies' curves: state-rel's L1 flattens by 1,000-1,200 steps (0.016 ->
  # 0.015 over the last 200); docs/design.md, "Training budgets".
  train:
    steps: 1200
    batch_size: 16
    lr: 0.003
    warmup_steps: 20
    log_every: 50
    checkpoint_every: 400
    threads: 1

layout:
  conditions: [c0, c2, f0, f0-shuffled]
  seed: 0
  tasks: [0, 4]
  shifts_cm: [0, 5, 10]

knockout:
  conditions: [f0, f0-shuffled]
  seeds: [0]
  modes: [zero, shuffle]

# Rollout videos for the report: replays of a fixed selection of recorded episodes
# (geocond.workflow_config.VIDEO_SELECTIONS): main, the first study seed's first held-out episode per
# (condition, task); layout, one episode per shift (first layout condition and task); frame, one
# episode per (state policy, angle). Trajectory figures are always drawn.
videos:
  experiments: [main, layout, frame]   # which selections to film; [] for none
  size: 256                            # pixels per camera; both cameras side by side
  frame_every: 4                       # one frame per N control steps: plays in real time at 20/N fps (5 fps)

# Where torch runs training, vision features and rollouts: auto = CUDA when available, else CPU.
device: auto

resources:
  gpu: 0                  # GPUs per training/evaluation job (paper profile on a cluster: 1)
  train_mem_mb: 4000
  evaluate_mem_mb: 3000

analysis:
  # A folder of supplied .jsonl records (e.g. a study's supplement): analyse only those, and run
  # nothing else. null: analyse the records this workflow produces.
  records_dir: null
  baseline: c0
  # Paired contrasts beyond "every condition vs the baseline"; each is [a, b]. The study's
  # (geocond.conditions.STUDY_CONTRASTS, which `geocond analyze` runs by default); [] for none.
  contrasts:
    - [c1, f0]
    - [c2, f0]
    - [f0, f0-shuffled]
    - [f0, b1]
  # Runs that failed to converge, CONDITION:SEED, for supplied records without training summaries
  # (the paper's supplement: ["b1:0"], Sec. 3.2). Every contrast with such a condition is
  # also reported with that seed excluded from both conditions. The workflow's own runs need no
  # entry: their training summaries say whether they converged.
  failed_runs: []
