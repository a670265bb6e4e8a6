# Picked up automatically by `snakemake` in this folder (workflow-specific default profile).
printshellcmds: true
show-failed-logs: true
keep-going: false
# Rerun a job when its code, inputs or params (config values) change, not only on mtime.
rerun-triggers: [mtime, params, input, code]
