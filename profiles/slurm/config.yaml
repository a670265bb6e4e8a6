# SLURM through snakemake-executor-plugin-slurm, for the paper profile:
#   snakemake all --configfile config/paper.yaml --workflow-profile profiles/slurm
# Set partition, account and GPU type here, not in the rules.
executor: slurm
jobs: 60
latency-wait: 60
retries: 1
printshellcmds: true
rerun-triggers: [mtime, params, input, code]
default-resources:
  slurm_partition: "gpu"        # your partition
  slurm_account: "your_account" # your account
  runtime: 240                  # minutes
  mem_mb: 16000
set-resources:
  train:
    gres: "gpu:a100:1"          # your GPU type
    cpus_per_task: 4
    runtime: 480
  vision_features:
    gres: "gpu:a100:1"
  evaluate:                     # every experiment's cells (main, frame, layout, knockout)
    gres: "gpu:a100:1"
    cpus_per_task: 2
  train_state_policy:
    gres: "gpu:a100:1"
