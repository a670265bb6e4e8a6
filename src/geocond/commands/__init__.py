"""The ``geocond`` command families, one module each, registered by :mod:`geocond.cli`: the top
layer, above every library module. Each imports the library it runs lazily, inside its handler,
so that ``geocond analyze`` starts without torch or MuJoCo."""
