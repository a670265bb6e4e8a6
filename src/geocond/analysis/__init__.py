"""Analysis: records -> ``summary.json`` (``summary``, the statistics in ``stats``, the training fit
in ``training``), LaTeX/HTML tables (``tables``, cell formatting in ``latex``), the figures
(``figures``) and trajectory figures (``trajectory_figures``), written atomically by ``run``
(``geocond analyze``)."""
