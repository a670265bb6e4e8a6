"""User-facing errors: the CLI prints their message (which names the file, field and expectation) and exits 2."""


class GeocondError(Exception):
    """A problem with the user's input or environment, reported without a traceback."""


class InputError(GeocondError):
    """Malformed input: the message names the file (and line or key) and what was expected."""
