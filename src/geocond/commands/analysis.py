"""``geocond analyze PATH... --out DIR [--baseline c0] [--contrast A B]... | --no-contrasts
[--training SUMMARY.json...] [--failed-run COND:SEED]...`` (:mod:`geocond.analysis.run`);
``geocond trajectories PATH... --out DIR`` (:mod:`geocond.analysis.trajectory_figures`)."""

from __future__ import annotations

import argparse


def _cmd_analyze(args: argparse.Namespace) -> int:
    from geocond.analysis.run import format_report, run_analysis
    from geocond.analysis.training import parse_failed_run

    if args.no_contrasts:
        contrasts = []
    elif args.contrast:
        contrasts = [tuple(c) for c in args.contrast]
    else:
        contrasts = None  # the study's
    result = run_analysis(args.paths, args.out, baseline=args.baseline, contrasts=contrasts,
                          training=args.training or (),
                          failed_runs=[parse_failed_run(f) for f in args.failed_run or ()],
                          allow_unknown_names=args.allow_unknown_names)
    print(format_report(result))
    return 0


def register(subparsers) -> None:
    from geocond.conditions import STUDY_CONTRASTS

    p = subparsers.add_parser(
        "analyze",
        help="statistics, LaTeX tables and figures from episode records",
        description="Analyse episode records (.jsonl files or folders of them): Wilson intervals, "
                    "exact paired McNemar tests, seed/task sensitivity, stage rates, frame/layout/"
                    "knockout summaries, and the training fit of the runs' training summaries. "
                    "Writes DIR/summary.json, DIR/tables/, DIR/figures/.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help=".jsonl record file or folder (searched recursively)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--baseline", default="c0", help="condition every other condition is compared with (default c0)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--contrast", nargs=2, action="append", metavar=("A", "B"),
                       help="paired contrast A vs B beyond 'vs baseline' (repeatable); replaces the "
                            "study's contrasts, which run by default where both conditions have records: "
                            + ", ".join(f"{a} {b}" for a, b in STUDY_CONTRASTS))
    which.add_argument("--no-contrasts", action="store_true",
                       help="no contrasts beyond 'every condition vs the baseline'")
    p.add_argument("--training", nargs="+", metavar="SUMMARY", default=[],
                   help="training summary.json files (or folders of them) of the analysed runs: the "
                        "training-fit table, and runs with converged: false count as failed runs")
    p.add_argument("--failed-run", action="append", metavar="COND:SEED", default=[],
                   help="a run that failed to converge, for records without training summaries "
                        "(repeatable, e.g. b1:0): every contrast with COND is also reported with "
                        "SEED excluded from both conditions")
    p.add_argument("--allow-unknown-names", action="store_true",
                   help="analyse conditions and knockout modes outside the registries (with a warning) "
                        "instead of rejecting them")
    p.set_defaults(func=_cmd_analyze)

    t = subparsers.add_parser(
        "trajectories", help="EE paths seen from above, from the trajectories stored beside the records",
        description="One figure per (condition, task) of main records, one grid (policy x angle) of frame "
                    "records: the end effector's path in the world x-y plane, successes and failures "
                    "drawn differently, with the object's and goal's start positions.")
    t.add_argument("paths", nargs="+", metavar="PATH", help=".jsonl record file or folder (trajectories beside them)")
    t.add_argument("--out", required=True, metavar="DIR", help="output folder (PNG files)")
    t.set_defaults(func=_cmd_trajectories)


def _cmd_trajectories(args: argparse.Namespace) -> int:
    from geocond.analysis.trajectory_figures import trajectory_figures

    paths = trajectory_figures(args.paths, args.out)
    print(f"[trajectories] {len(paths)} figures in {args.out}")
    return 0
