"""``geocond evaluate``: one cell of any experiment (main, frame, layout, knockout)."""

from __future__ import annotations

import argparse

from geocond.settings import add_run_options


def positive_int(text: str) -> int:
    """An argparse type: a whole number >= 1 (0 would write an empty cell, -1 drop the last state)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number (at least 1), got {value}")
    return value


def register(subparsers) -> None:
    p = subparsers.add_parser("evaluate", help="closed-loop rollouts of one saved policy on one task (one cell)")
    p.add_argument("--experiment", required=True, help="main | frame | layout | knockout (geocond.experiments)")
    p.add_argument("--policy", required=True, help="a saved policy folder (geocond train's OUT/policy)")
    p.add_argument("--task", type=int, required=True)
    p.add_argument("--seed", type=int, required=True, help="the policy's training seed (also seeds the simulator)")
    p.add_argument("--variants", nargs="+", default=[], help="the experiment's variant values (angles, shifts in cm, knockout modes)")
    p.add_argument("--episodes", type=positive_int, default=None, help="only the first N initial states (required by frame)")
    add_run_options(p, ("backbone", "sim"), "episode records (.jsonl)", manifest="split manifest (initial states)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from geocond.evaluate.rollout import evaluate_saved_policy
    from geocond.settings import resolve_device, run_settings

    settings = run_settings(args)
    evaluate_saved_policy(args.experiment, args.policy, args.manifest, args.task, args.seed, args.variants,
                          args.episodes, settings, resolve_device(args.device), args.out)
    return 0
