# The powered CPU study (beyond the paper): the CPU study's conditions, tasks and diagnostics with
# enough seeds and held-out states for every contrast against c0 to detect a 10-point difference.
# Layered over the CPU study, which is layered over config/config.yaml:
#   snakemake -j2 all --configfile config/cpu-study.yaml config/cpu-study-powered.yaml
#
# Sizes, from the paper-count CPU study's discordance (docs/results.md): its contrasts against c0
# had 7-20% discordant pairs, the paper's 20-34%. The exact McNemar test at 80% power and alpha
# 0.05 (geocond.analysis.stats.detectable_difference_pp) detects 10 pp or less over 270 pairs up to
# 30% discordance (9.6 pp), over 225 pairs only up to 25% (9.6 pp; 10.5 at 30%). Seeds: the
# seed-level sign-flip test's smallest possible p is 2/2^seeds, 0.0625 with five seeds: it could
# never reject at 0.05. Six seeds (0.031) x 3 tasks x 15 held-out states = 270 pairs per condition.
study:
  seeds: [0, 1, 2, 3, 4, 5]

# The host's training step compiled (torch.compile, every batch padded to the longest sequence):
# 1.5x a step after a ~50 s first compile per condition, which the condition's other seeds read
# from inductor's cache (docs/benchmarks.md, "Training step"). Compiled kernels round differently,
# so these policies are not the ones eager training would give; the paper-count profile trains eagerly.
train:
  compile: true

# Demonstrations: the scripted expert succeeds from 47 of task 4's 50 initial states (it fails
# from states 6, 29 and 43; 50 of 50 in tasks 0 and 8), so every task takes 47: 32 train + 15 held
# out (the paper-count profile trains on 35).
data:
  demos_per_task: 47
  n_train: 32
  n_heldout: 15
