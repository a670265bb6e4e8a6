# Embedded default profile: runs on a 2-core CPU machine with nothing downloaded.
# Every key is described in workflow/schemas/config.schema.yaml.

# Analysis of episode records (geocond analyze).
analysis:
  # Point at a folder of supplied .jsonl records (e.g. a study's supplement) to run only the
  # analysis on them; null analyses the records this workflow produces.
  records_dir: null
  baseline: c0
  # Extra paired contrasts beyond "every condition vs the baseline"; each is [a, b].
  contrasts:
    - [c1, f0]
    - [c2, f0]
    - [f0, f0-shuffled]
    - [f0, b1]
