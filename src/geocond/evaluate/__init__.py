"""Closed-loop evaluation: one cell of any experiment (:mod:`geocond.experiments`) -> episode records
(:mod:`geocond.records`), through one runner for every policy (``geocond evaluate``)."""
