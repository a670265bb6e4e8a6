"""A run's analysis beside the paper's numbers: Tables 2-4 and Fig. 2, as Markdown.

Reads the ``summary.json`` that ``geocond analyze`` writes and prints, for each of the paper's
result tables, the run's values next to the paper's (typed in below from the study's text, Sec. 3):
held-out success with Wilson intervals and exact McNemar tests against c0 (Table 2), the
sensitivity differences with the smallest paired difference each contrast's episodes can detect
(Table 3, with the paper's per-seed differences and leave-one-seed-out ranges), the layout shift
(Table 4), the frame diagnostic (Fig. 2) and the conditions' ordering (equal success counts written
as ties; Kendall's tau between the run's and the paper's success counts, scipy). The paper's values
are printed as its text gives them (p = 0.0075, 0.28, 1.0; a distance of 0.050 m).

    python bench/compare_paper.py results/analysis/summary.json > cpu-study-tables.md

Nothing here is fitted to the paper: the paper's values are only printed beside the run's.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

# The paper's numbers are typed in as its text prints them (p = 0.050 is not 0.05; 0.28 is not 0.280),
# and printed as they are. Table 2 (held-out success, 90 episodes per condition) and the vs-c0 tests.
PAPER_MAIN = {
    "f0-shuffled": (33, "18-7", "0.043"), "c2": (31, "16-7", "0.093"), "f0": (26, "14-10", "0.541"),
    "c1": (25, "12-9", "0.664"), "c0": (22, None, None), "b1": (10, "3-15", "0.0075"),
}
# Sec. 3's other paired contrasts (wins-losses, p) and Table 3 (seed 0 / 1 / 2, LOSO range, without
# task 8; pp). c2 - f0 is in Sec. 3.1's text only, without a Table 3 row.
PAPER_CONTRASTS = {
    ("c1", "f0"): ("13-14", "1.0", ("-10.0", "-6.7", "13.3"), ("-8.3", "3.3"), "-6.7"),
    ("c2", "c0"): ("16-7", "0.093", ("20.0", "16.7", "-6.7"), ("5.0", "18.3"), "11.7"),
    ("f0", "f0-shuffled"): ("12-19", "0.28", ("-6.7", "6.7", "-23.3"), ("-15.0", "0.0"), "-1.7"),
    ("f0", "b1"): ("20-4", "0.0015", ("36.7", "16.7", "0.0"), ("8.3", "26.7"), "26.7"),
    ("b1", "c0"): ("3-15", "0.0075", ("-23.3", "-6.7", "-10.0"), ("-16.7", "-8.3"), "-20.0"),
    ("c2", "f0"): ("15-10", "0.42", None, None, None),
}
# Table 4: success /20, reach %, mean minimum EE-object distance (m) at 0, 5, 10 cm.
PAPER_LAYOUT = {
    "c0": (("7", "1", "0"), ("70", "30", "10"), ("0.048", "0.061", "0.096")),
    "c2": (("12", "1", "0"), ("80", "50", "5"), ("0.054", "0.069", "0.102")),
    "f0": (("12", "1", "0"), ("70", "15", "10"), ("0.056", "0.075", "0.099")),
    "f0-shuffled": (("15", "3", "0"), ("85", "55", "5"), ("0.050", "0.062", "0.094")),
}
# Fig. 2 (Sec. 3.3): successes /10 at 0, 45, 90 degrees, mean minimum distance (m) and the stage rates
# pooled over 45 and 90 degrees (reach / grasp / transport %); None: not stated.
PAPER_FRAME = {
    "state-abs": (("4", "0", "0"), ("0.047", "0.107", "0.371"), None),
    "state-rel": (("7", "7", "7"), None, ("100", "100", "100")),
    "state-abs-mlp": (("2", None, None), None, None),
}
SHIFTS, ANGLES = ("0", "5", "10"), ("0", "45", "90")


def _p(p) -> str:
    """A run's p-value as the paper's Table 2 prints its own: three decimals, two significant digits
    below 0.01, 1.0 for 1."""
    if p is None:
        return "-"
    if p < 0.01:
        return f"{p:.2g}"
    return "1.0" if round(p, 3) >= 1 else f"{p:.3f}"


def _pp(x) -> str:
    """Percentage points with their sign; no difference is 0.0, neither a gain nor a loss."""
    if x is None:
        return "-"
    return "0.0" if round(x, 1) == 0 else f"{x:+.1f}"


def _paper_pp(text) -> str:
    """A paper value in percentage points, signed as the run's are (the paper writes 13.3 for +13.3)."""
    return "-" if text is None else _pp(float(text))


def _joined(values) -> str:
    return " / ".join("-" if v is None else v for v in values)


def _ranked(names, count) -> str:
    """Names by count, highest first; equal counts are a tie, written with '=' (not '>')."""
    order = sorted(names, key=lambda n: -count(n))
    text = f"{order[0]} ({count(order[0])})"
    for prev, name in zip(order, order[1:]):
        text += f" {'=' if count(name) == count(prev) else '>'} {name} ({count(name)})"
    return text


def _contrast(main: dict, a: str, b: str) -> dict | None:
    return next((c for c in main["contrasts"] if c["a"] == a and c["b"] == b), None)


def main_table(summary: dict) -> list[str]:
    conds = summary["main"]["conditions"]
    lines = ["| condition | run: success | rate [Wilson 95%] | vs c0 (wins-losses, exact McNemar p) "
             "| paper: success | paper: vs c0 |", "|---|---:|---|---|---:|---|"]
    for name, c in sorted(conds.items(), key=lambda kv: -kv[1]["successes"]):
        lo, hi = c["wilson_pct"]
        vs = c["vs_baseline"]
        ours = f"{vs['wins']}-{vs['losses']}, {_p(vs['p'])}" if vs else "-"
        paper = PAPER_MAIN.get(name)
        paper_s = f"{paper[0]}/90" if paper else "-"
        paper_vs = f"{paper[1]}, {paper[2]}" if paper and paper[1] else "-"
        lines.append(f"| {name} | {c['successes']}/{c['n']} | {c['rate_pct']:.1f} [{lo:.1f}, {hi:.1f}] | {ours} "
                     f"| {paper_s} | {paper_vs} |")
    return lines


def sensitivity_table(summary: dict) -> list[str]:
    lines = ["| contrast | run: wins-losses, p | diff (pp) | smallest detectable (pp) | per seed 0 / 1 / 2 "
             "| LOSO range | without task 8 | paper: wins-losses, p | paper: diff per seed | paper: LOSO range "
             "| paper: without task 8 |",
             "|---|---|---:|---:|---|---|---:|---|---|---|---:|"]
    for (a, b), (wl, p, seeds, loso, no8) in PAPER_CONTRASTS.items():
        c = _contrast(summary["main"], a, b) or _contrast(summary["main"], b, a)
        if c is None:
            continue
        sign = 1 if c["a"] == a else -1  # report in the paper's direction a - b
        per_seed = " / ".join(_pp(sign * v) for _k, v in sorted(c["per_seed_pp"].items()))
        rng = c["loso_range_pp"]
        rng_s = "-" if rng is None else f"[{_pp(min(sign * r for r in rng))}, {_pp(max(sign * r for r in rng))}]"
        no_task8 = c["without_task_pp"].get("8")
        wins, losses = (c["wins"], c["losses"]) if sign == 1 else (c["losses"], c["wins"])
        mde = c.get("detectable_diff_pp")
        paper_seeds = " / ".join(_paper_pp(v) for v in seeds) if seeds else "-"
        paper_loso = f"[{_paper_pp(loso[0])}, {_paper_pp(loso[1])}]" if loso else "-"
        lines.append(
            f"| {a} - {b} | {wins}-{losses}, {_p(c['p'])} | {_pp(sign * c['diff_pp'])} "
            f"| {'-' if mde is None else f'{mde:.1f}'} | {per_seed} | {rng_s} "
            f"| {_pp(None if no_task8 is None else sign * no_task8)} | {wl}, {p} "
            f"| {paper_seeds} | {paper_loso} | {_paper_pp(no8)} |")
    return lines


def layout_table(summary: dict) -> list[str]:
    lines = ["| condition | run: success 0 / 5 / 10 cm | reach % | min EE-obj (m) | invalid placements "
             "| paper: success /20 | paper: reach % | paper: min EE-obj (m) |", "|---|---|---|---|---|---|---|---|"]
    for name, by_shift in summary.get("layout", {}).items():
        cells = [by_shift.get(s) for s in SHIFTS]
        succ = " / ".join(f"{c['successes']}/{c['n']}" if c else "-" for c in cells)
        reach = " / ".join(f"{c['stages_pct']['reach']:.0f}" if c else "-" for c in cells)
        dist = " / ".join(f"{c['mean_min_dist_m']:.3f}" if c and c["mean_min_dist_m"] is not None else "-"
                          for c in cells)
        invalid = " / ".join(str(c.get("invalid_placements", 0)) if c else "-" for c in cells)
        paper = PAPER_LAYOUT.get(name)
        p_s, p_r, p_d = (_joined(part) for part in paper) if paper else ("-",) * 3
        lines.append(f"| {name} | {succ} | {reach} | {dist} | {invalid} | {p_s} | {p_r} | {p_d} |")
    return lines


def frame_table(summary: dict) -> list[str]:
    lines = ["| policy | run: success 0 / 45 / 90 deg | mean min distance (m) | stages pooled over 45 and 90 "
             "(reach / grasp / transport %) | paper: success /10 | paper: distance (m) | paper: stages pooled |",
             "|---|---|---|---|---|---|---|"]
    for name, by_angle in summary.get("frame", {}).items():
        cells = [by_angle.get(a) for a in ANGLES]
        succ = " / ".join(f"{c['successes']}/{c['n']}" if c else "-" for c in cells)
        dist = " / ".join(f"{c['mean_min_dist_m']:.3f}" if c else "-" for c in cells)
        rotated = [c for c in cells[1:] if c]
        n = sum(c["n"] for c in rotated)
        pooled = " / ".join(f"{sum(c['stages_pct'][s] * c['n'] for c in rotated) / n:.0f}"
                            for s in ("reach", "grasp", "transport")) if n else "-"
        paper = PAPER_FRAME.get(name)
        p_s, p_d, p_st = (_joined(part) if part else "-" for part in paper) if paper else ("-",) * 3
        lines.append(f"| {name} | {succ} | {dist} | {pooled} | {p_s} | {p_d} | {p_st} |")
    return lines


def ordering(summary: dict) -> list[str]:
    from scipy.stats import kendalltau

    conds = summary["main"]["conditions"]
    names = [n for n in PAPER_MAIN if n in conds]
    tau = kendalltau([conds[n]["successes"] for n in names], [PAPER_MAIN[n][0] for n in names])
    return [f"- run: {_ranked(names, lambda n: conds[n]['successes'])}",
            f"- paper: {_ranked(names, lambda n: PAPER_MAIN[n][0])}",
            f"- Kendall's tau between the two success counts: {tau.statistic:.2f} (p = {_p(tau.pvalue)}, "
            f"{len(names)} conditions)"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("summary", help="results/analysis/summary.json of a run")
    args = ap.parse_args(argv)
    try:
        summary = json.loads(Path(args.summary).read_text())
    except (OSError, ValueError) as exc:
        print(f"compare_paper: {args.summary}: {exc}", file=sys.stderr)
        return 2
    sections = [("Table 2: held-out success", main_table(summary)),
                ("Table 3: sensitivity (percentage points, a - b)", sensitivity_table(summary)),
                ("Table 4: layout shift", layout_table(summary)),
                ("Fig. 2: frame relabeling", frame_table(summary)),
                ("The conditions' ordering", ordering(summary))]
    for title, lines in sections:
        print(f"### {title}\n")
        print("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
