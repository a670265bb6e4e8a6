# SLURM through snakemake-executor-plugin-slurm, for the paper profile:
#   snakemake all --configfile config/paper.yaml --workflow-profile profiles/slurm
# Set partition, account and GPU type here, not in the rules.
executor: slurm
jobs: 60
latency-wait: 60
retries: 1
printshellcmds: true
rerun-triggers: [mtime, params, input, code]
# Job states from squeue, not sacct: sacct reports a job cancelled by a user or an admin as
# "CANCELLED by <uid>", which the plugin (2.8.0) does not recognise as failed, so it waits for that
# job forever and `retries` never resubmits it. squeue says "CANCELLED". The plugin itself goes back
# to sacct where the cluster forgets finished jobs sooner than 120 s (MinJobAge).
slurm-status-command: squeue
default-resources:
  slurm_partition: "gpu"        # your partition
  slurm_account: "your_account" # your account
  runtime: 240                  # minutes
  mem_mb: 16000
# The GPU rules ask for `gpu` GPUs themselves (config resources.gpu: 1 in paper.yaml); gpu_model
# gives their type, and the plugin submits `--gpus=<model>:<gpu>`. (A `gres: gpu:<model>:1` here as
# well would add an untyped --gpus to the typed --gres, which sbatch refuses.)
set-resources:
  train:
    gpu_model: "a100"           # your GPU type
    cpus_per_task: 4
    runtime: 480
  vision_features:
    gpu_model: "a100"
  evaluate: &evaluate           # one job per (experiment, policy, seed, task) cell: knockout
    gpu_model: "a100"
    cpus_per_task: 2
  evaluate_main: *evaluate      # the same per (condition, seed, task): its main and fit cells
  evaluate_layout: *evaluate    # the same, on the layout tasks
  evaluate_frame: *evaluate     # the same, on the frame task
  train_state_policy:
    gpu_model: "a100"
# Where start-up dominates a cell (short cells: the queue wait, the job's Snakemake and geocond
# start), submit up to N cells of one (experiment, policy, seed) as one SLURM job: uncomment the
# lines below (or pass them as --group-components). Each names the `group:` of the evaluation
# rules, wildcards left in (workflow/rules/common.smk: EVAL_GROUP, SHARED_EVAL_GROUP); local runs
# ignore groups. Each cell still runs its own `geocond evaluate` (its own host and simulator
# start); the group saves the submissions. Its cells run side by side, so a group job asks for the
# sum of their mem_mb, cpus_per_task and gpu (N of each, on one node: N at most what a node has),
# and each cell's process takes the first GPU it sees (device: auto), so group CPU cells.
# group-components:
#   - "eval-{experiment}-{policy}-seed{seed}=3"
#   - "eval-main+fit-{policy}-seed{seed}=3"
