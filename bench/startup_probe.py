"""Runs one ``geocond`` command in this process and reports how far its start-up got (the probe of
``bench/bench_startup.py``; it runs whichever geocond ``PYTHONPATH`` or the environment gives).

    python bench/startup_probe.py [--marker MODULE:FUNCTION ...] [--heavy MODULE ...] -- GEOCOND-ARGS ...

A marker is patched in as its module is imported (the import itself is not moved); the process
exits with status 0 when the first marker is first called, i.e. where the job's real work begins.
Without one (or when none is called) the command runs to its end and the probe exits with the
command's status. Last line on stderr: ``GEOCOND-STARTUP {"marker_reached": ..., "imported": [...]}``,
the ``--heavy`` modules the process had imported by then.
"""

import argparse
import importlib.abc
import importlib.util
import json
import os
import sys

REPORT_PREFIX = "GEOCOND-STARTUP "


def report(reached: bool, heavy: list[str]) -> None:
    sys.stdout.flush()
    seen = sorted(m for m in heavy if m in sys.modules)
    sys.stderr.write("\n" + REPORT_PREFIX + json.dumps({"marker_reached": reached, "imported": seen}) + "\n")
    sys.stderr.flush()


class MarkerFinder(importlib.abc.MetaPathFinder):
    """Imports ``module`` as usual, then replaces its ``function`` by one that reports and exits."""

    def __init__(self, marker: str, heavy: list[str]):
        self.module_name, self.function_name = marker.split(":")
        self.heavy = heavy

    def find_spec(self, name, path=None, target=None):
        if name != self.module_name:
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        execute = spec.loader.exec_module

        def exec_module(module):
            execute(module)

            def reached(*args, **kwargs):
                report(True, self.heavy)
                os._exit(0)

            setattr(module, self.function_name, reached)

        spec.loader.exec_module = exec_module
        return spec


def main(argv: list[str]) -> int:
    split = argv.index("--") if "--" in argv else len(argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--marker", action="append", default=[], help="MODULE:FUNCTION whose first call ends the run")
    ap.add_argument("--heavy", nargs="*", default=[], help="modules to report as imported or not")
    args = ap.parse_args(argv[:split])
    if split == len(argv):
        ap.error("give the geocond arguments after --")
    for marker in args.marker:
        sys.meta_path.insert(0, MarkerFinder(marker, args.heavy))
    from geocond.cli import main as geocond_main

    rc = geocond_main(argv[split + 1:])
    report(False, args.heavy)
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
