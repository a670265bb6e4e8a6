"""What a follow-up study would need to resolve a difference of a given size, from a run's seeds.

Reads a run's ``summary.json`` (``geocond analyze``) and prints, per contrast, the seed-level
quantities the run observed (``seed_level``: the spread the seeds add beyond the binomial part,
``between_seed_sd_pp``, and the share of discordant pairs) and, for several numbers of held-out
states per task, the fewest seeds with which the seed-level test (a t test on the per-seed
differences, :func:`geocond.analysis.stats.seed_level_power`) reaches the power asked for:

    python bench/plan_follow_up.py results/analysis/summary.json --diff-pp 5

Also the pairs the exact McNemar test over independent pairs would need
(:func:`geocond.analysis.stats.detectable_difference_pp`, up to 2,000), which ignores the seeds. The observed
between-seed spread of three seeds is itself uncertain; ``--between-seed-sd-pp`` overrides it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from geocond.analysis import stats


def fewest_seeds(diff_pp, between_sd_pp, discordant, pairs_per_seed, power, max_seeds):
    for n_seeds in range(2, max_seeds + 1):
        if stats.seed_level_power(n_seeds, pairs_per_seed, diff_pp, between_sd_pp, discordant) >= power:
            return n_seeds
    return None


def fewest_pairs(diff_pp, discordant, power, max_pairs=2000):
    lo, hi = 1, max_pairs
    found = stats.detectable_difference_pp(hi, discordant, power=power)
    if found is None or found > diff_pp:
        return None
    while lo < hi:  # the detectable difference falls as pairs are added
        mid = (lo + hi) // 2
        d = stats.detectable_difference_pp(mid, discordant, power=power)
        if d is not None and d <= diff_pp:
            hi = mid
        else:
            lo = mid + 1
    return lo


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summary", type=Path)
    ap.add_argument("--diff-pp", type=float, default=5.0, help="the difference to resolve (pp)")
    ap.add_argument("--power", type=float, default=stats.POWER)
    ap.add_argument("--tasks", type=int, default=3)
    ap.add_argument("--states", type=int, nargs="+", default=[10, 15, 50], help="held-out states per task")
    ap.add_argument("--between-seed-sd-pp", type=float, default=None)
    ap.add_argument("--max-seeds", type=int, default=200)
    args = ap.parse_args(argv)

    summary = json.loads(args.summary.read_text(encoding="utf-8"))
    contrasts = (summary.get("main") or {}).get("contrasts") or []
    print(f"# Resolving {args.diff_pp:g} pp at {args.power:.0%} power, alpha {stats.ALPHA}, {args.tasks} tasks\n")
    head = ["contrast", "discordant", "between-seed sd (pp)", "McNemar pairs (seeds ignored)"]
    head += [f"seeds at {s} states/task" for s in args.states]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for c in contrasts:
        sl = c.get("seed_level") or {}
        discordant = _discordant_share(summary, c)
        sd = args.between_seed_sd_pp if args.between_seed_sd_pp is not None else sl.get("between_seed_sd_pp")
        row = [f"{c['a']} - {c['b']}", f"{discordant:.1%}", "n/a" if sd is None else f"{sd:.1f}"]
        mc = fewest_pairs(args.diff_pp, discordant, args.power) if discordant > 0 else None
        row.append("> 2000" if mc is None else str(mc))
        for states in args.states:
            seeds = None if sd is None else fewest_seeds(args.diff_pp, sd, discordant, args.tasks * states,
                                                         args.power, args.max_seeds)
            row.append(f"> {args.max_seeds}" if seeds is None else str(seeds))
        print("| " + " | ".join(row) + " |")
    return 0


def _discordant_share(summary: dict, contrast: dict) -> float:
    """(wins + losses) / pairs: the pairs are each condition's n (identical keys)."""
    n = summary["main"]["conditions"][contrast["a"]]["n"]
    return (contrast["wins"] + contrast["losses"]) / n


if __name__ == "__main__":
    raise SystemExit(main())
