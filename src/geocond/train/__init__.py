"""Behaviour cloning of any registered policy (:mod:`geocond.policies`): the settings in
``configuration``, the batches in ``batching``, resumption in ``resume``, the loop in ``loop``,
the workflow's entry point in ``run`` (``geocond train``)."""
