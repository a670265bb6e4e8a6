"""The analysis of a set of episode records (``geocond analyze``): validates every record and computes everything first; only then writes ``DIR/summary.json``,
``DIR/tables/`` and ``DIR/figures/`` (built in a temporary folder beside DIR, then moved in),
so a rejected input leaves DIR untouched.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

OUTPUT_NAMES = ("summary.json", "tables", "figures")
SKIP_REASONS = {
    "main": "no main-experiment records",
    "sensitivity": "no main-experiment records or no contrasts",
    "cells": "no main-experiment records",
    "layout": "no layout records",
    "frame": "no frame records",
    "knockout": "no knockout records",
    "training": "no training summaries (--training)",
}


@dataclass
class AnalysisResult:
    summary: dict
    out: Path
    tables: list[str] = field(default_factory=list)  # table names written
    skipped_tables: list[str] = field(default_factory=list)  # names skipped (no records)
    figures: list[str] = field(default_factory=list)  # figure file names written


def run_analysis(paths: Sequence[str | Path], out: str | Path, baseline: str = "c0",
                 contrasts: Sequence[tuple[str, str]] | None = None,
                 training: Sequence[str | Path] = (),
                 failed_runs: Sequence[tuple[str, int]] = ()) -> AnalysisResult:
    """Load, validate and summarise records (and training summaries), then write summary, tables
    and figures under ``out``. ``contrasts`` None: the study's (geocond.conditions.STUDY_CONTRASTS)
    among the conditions present; ``failed_runs``: (condition, seed) runs declared failed, beside
    those whose training summary says ``converged: false``.

    Raises geocond.errors.InputError (writing nothing) for any rejected input.
    """
    from geocond.analysis import figures, tables
    from geocond.analysis.training import load_training_summaries
    from geocond.records import load_records
    from geocond.analysis.summary import summarize

    records = load_records(paths)
    runs = load_training_summaries(training)
    summary = summarize(records, baseline=baseline,
                        contrasts=None if contrasts is None else [tuple(c) for c in contrasts],
                        training=runs, declared_failed=[(c, int(s)) for c, s in failed_runs])
    summary_text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    built = tables.build_tables(summary)
    rendered = {n: (t.to_latex(), t.to_html()) for n, t in built.items() if t is not None}

    out = Path(out)
    result = AnalysisResult(summary, out, tables=list(rendered),
                            skipped_tables=[n for n, t in built.items() if t is None])
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        (tmp / "summary.json").write_text(summary_text, encoding="utf-8")
        (tmp / "tables").mkdir()
        for name, (tex, page) in rendered.items():
            (tmp / "tables" / f"{name}.tex").write_text(tex, encoding="utf-8")
            (tmp / "tables" / f"{name}.html").write_text(page, encoding="utf-8")
        result.figures = [p.name for p in figures.make_figures(summary, tmp / "figures")]
        out.mkdir(parents=True, exist_ok=True)
        for name in OUTPUT_NAMES:
            target = out / name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            elif target.exists() or target.is_symlink():
                target.unlink()
            os.replace(tmp / name, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return result


def format_report(result: AnalysisResult) -> str:
    """The short human summary printed to stdout."""
    from geocond.analysis.tables import fexcluded, fl1, fmean_sd, fnum, fp, fwl

    s = result.summary
    lines = []
    if s["training"]:
        lines.append("training fit (final L1, mean \u00b1 sd over seeds):")
        for name, t in s["training"].items():
            seeds = ", ".join(f"{seed}: {fl1(g['final_l1'])}{'' if g['converged'] else ' (not converged)'}"
                              for seed, g in t["seeds"].items())
            label = "seed" if len(t["seeds"]) == 1 else "seeds"
            lines.append(f"  {name:<14} {fmean_sd(t['mean_l1'], t['sd_l1']):<15} {label} {seeds}")
    if s["failed_runs"]:
        lines.append("failed runs (contrasts also reported with their seed excluded): " + ", ".join(
            f"{f['condition']} seed {f['seed']} ({' and '.join(f['sources'])})" for f in s["failed_runs"]))
    main = s["main"]
    if main:
        lines.append(f"main experiment (baseline {main['baseline']}):")
        baseline_contrasts = {c["a"]: c for c in main["contrasts"][:len(main["conditions"]) - 1]}
        for name, c in sorted(main["conditions"].items(), key=lambda kv: -kv[1]["rate_pct"]):
            vs = c["vs_baseline"]
            vs_txt = "baseline" if vs is None else f"vs {main['baseline']} {fwl(vs['wins'], vs['losses'])}, p={fp(vs['p'])}"
            if vs is not None and baseline_contrasts[name]["excluding_failed"]:
                vs_txt += f" ({fexcluded(baseline_contrasts[name]['excluding_failed'])})"
            err = f", {c['errors']} errored" if c["errors"] else ""
            lines.append(f"  {name:<14} {c['successes']:>4}/{c['n']:<4} {fnum(c['rate_pct']):>5}% "
                         f"[{fnum(c['wilson_pct'][0])}, {fnum(c['wilson_pct'][1])}]  {vs_txt}{err}")
        extra = main["contrasts"][len(main["conditions"]) - 1:]
        if extra:
            lines.append("contrasts:")
            for c in extra:
                excl = f" ({fexcluded(c['excluding_failed'])})" if c["excluding_failed"] else ""
                lines.append(f"  {c['a']} - {c['b']}: {fnum(c['diff_pp'])} pp, "
                             f"{fwl(c['wins'], c['losses'])}, p={fp(c['p'])}{excl}")
        for c in main["skipped_contrasts"]:
            lines.append(f"skipped contrast {c['a']} - {c['b']}: {c['reason']}")
    else:
        lines.append("main experiment: no records (contrasts not computed)")
    for exp, label in (("frame", "angle"), ("layout", "shift")):
        if s[exp]:
            lines.append(f"{exp}:")
            for name, by in s[exp].items():
                cells = ", ".join(f"{lvl}: {g['successes']}/{g['n']}" for lvl, g in by.items())
                lines.append(f"  {name:<14} by {label}: {cells}")
    if s["knockout"]:
        lines.append("knockout:")
        for name, by in s["knockout"].items():
            for mode, g in by.items():
                vs = g["vs_main"]
                vs_txt = ("no paired main records" if vs is None else
                          f"vs main {fwl(vs['wins'], vs['losses'])}, p={fp(vs['p'])} over {g['paired_n']} keys")
                lines.append(f"  {name:<14} {mode}: {g['successes']}/{g['n']}, {vs_txt}")
    for name in result.skipped_tables:
        lines.append(f"skipped tables/{name}.tex: {SKIP_REASONS.get(name, 'nothing to tabulate')}")
    if not s["main"]:
        lines.append("skipped figures/stages: no main-experiment records")
    if not s["frame"]:
        lines.append("skipped figures/frame: no frame records")
    lines.append(f"wrote {result.out / 'summary.json'}, {len(result.tables)} tables, "
                 f"{len(result.figures)} figure files under {result.out}")
    return "\n".join(lines)
