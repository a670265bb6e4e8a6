"""Closed-loop evaluation: one cell of any experiment (:mod:`geocond.experiments`) -> episode records
(:mod:`geocond.records`), through one runner for every policy (``rollout``, ``geocond evaluate``):
the policy's inputs (``encoders``), how an episode starts and is judged (``episode``), a cell's
partial records and resume (``partial``), the stored trajectories (``trajectory_files``), replays
(``replay``) and videos (``videos``)."""
