"""``geocond analyze PATH... --out DIR [--baseline c0] [--contrast A B]...`` (:mod:`geocond.analysis.run`)."""

from __future__ import annotations

import argparse


def _cmd_analyze(args: argparse.Namespace) -> int:
    from geocond.analysis.run import format_report, run_analysis

    result = run_analysis(args.paths, args.out, baseline=args.baseline,
                          contrasts=[tuple(c) for c in (args.contrast or [])],
                          allow_unknown_names=args.allow_unknown_names)
    print(format_report(result))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="statistics, LaTeX tables and figures from episode records",
        description="Analyse episode records (.jsonl files or folders of them): Wilson intervals, "
                    "exact paired McNemar tests, seed/task sensitivity, stage rates, frame/layout/"
                    "knockout summaries. Writes DIR/summary.json, DIR/tables/, DIR/figures/.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help=".jsonl record file or folder (searched recursively)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--baseline", default="c0", help="condition every other condition is compared with (default c0)")
    p.add_argument("--contrast", nargs=2, action="append", metavar=("A", "B"),
                   help="extra paired contrast A vs B (repeatable)")
    p.add_argument("--allow-unknown-names", action="store_true",
                   help="analyse conditions and knockout modes outside the registries (with a warning) "
                        "instead of rejecting them")
    p.set_defaults(func=_cmd_analyze)
