"""Behaviour cloning of any registered policy (:mod:`geocond.policies`): the recipe in ``trainer``,
the workflow's entry point in ``run`` (``geocond train``)."""
