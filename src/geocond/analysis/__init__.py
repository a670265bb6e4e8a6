"""Analysis stage: records -> summary.json, LaTeX/HTML tables, figures (`geocond analyze`)."""
