"""The ``geocond`` command. Each command family (:mod:`geocond.commands`) registers itself here
through ``register(subparsers)``."""

from __future__ import annotations

import argparse
import importlib
import sys

from geocond.errors import GeocondError

# Modules that define ``register(subparsers)``; imported lazily so ``geocond analyze`` does not
# import torch or MuJoCo.
COMMAND_MODULES = [
    "geocond.commands.analysis",
    "geocond.commands.model",
    "geocond.commands.data",
    "geocond.commands.train",
    "geocond.commands.evaluate",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="geocond", description=__doc__)
    subparsers = parser.add_subparsers(dest="command", required=True)
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except GeocondError as err:
        print(f"geocond {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
