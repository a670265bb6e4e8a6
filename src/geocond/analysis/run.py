"""The analysis of a set of episode records (``geocond analyze``): validates every record and computes everything first; only then writes ``DIR/summary.json``,
``DIR/tables/`` and ``DIR/figures/``, so a rejected input leaves DIR untouched.

They are built in a staging folder inside DIR (``DIR/.geocond-staging-*``: in DIR's own file system,
also when DIR is a link to another one or a mount point) and then moved in as a whole or not at all
(:func:`move_into_place`): each old file of the same name is set aside in ``DIR/.geocond-backup-*``
first, and a move that fails puts every one back. Files in DIR that the analysis does not write are
kept.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from geocond.analysis import figures, tables
from geocond.analysis.latex import format_excluded, format_l1, format_mean_sd, format_number, format_p_value, format_trainable, format_wins_losses
from geocond.analysis.summary import fit_warnings, invalid_placement, summarize
from geocond.analysis.training import load_training_summaries
from geocond.errors import InputError
from geocond.files import check_output_folder, output_folder, refuse_link, write_text
from geocond.names import check_names
from geocond.records import load_records

OUTPUT_NAMES = ("summary.json", "tables", "figures")
STAGING_PREFIX = ".geocond-staging-"  # inside --out: the renames stay on its file system
BACKUP_PREFIX = ".geocond-backup-"
SKIP_REASONS = {
    "conditions": "no registered condition in the records or training summaries",
    "main": "no main-experiment records",
    "sensitivity": "no main-experiment records or no contrasts",
    "cells": "no main-experiment records",
    "layout": "no layout records",
    "frame": "no frame records",
    "knockout": "no knockout records",
    "fit": "no fit records",
    "training": "no training summaries (--training)",
}


@dataclass
class AnalysisResult:
    summary: dict
    out: Path
    tables: list[str] = field(default_factory=list)  # table names written
    skipped_tables: list[str] = field(default_factory=list)  # names skipped (no records)
    figures: list[str] = field(default_factory=list)  # figure file names written
    warnings: list[str] = field(default_factory=list)  # e.g. names outside the registries (allowed)
    kept: list[str] = field(default_factory=list)  # files already in --out that the analysis did not write


def record_counts(records) -> dict:
    """summary.json's ``records``: how many episodes, how many ended before their first
    observation (null ``min_ee_obj_dist``: failures, left out of the mean distances), and how many
    layout placements could not be made (left out of the layout's n and distance means)."""
    return {"episodes": len(records), "no_observation": sum(r.min_ee_obj_dist is None for r in records),
            "invalid_placements": sum(r.experiment == "layout" and invalid_placement(r) for r in records)}


def run_analysis(paths: Sequence[str | Path], out: str | Path, baseline: str = "c0",
                 contrasts: Sequence[tuple[str, str]] | None = None,
                 training: Sequence[str | Path] = (),
                 failed_runs: Sequence[tuple[str, int]] = (),
                 allow_unknown_names: bool = False) -> AnalysisResult:
    """Load, validate and summarise records (and training summaries), then write summary, tables
    and figures under ``out``. ``contrasts`` None: the study's (geocond.conditions.STUDY_CONTRASTS)
    among the conditions present; ``failed_runs``: (condition, seed) runs declared failed, beside
    those whose training summary says ``converged: false``.

    Raises geocond.errors.InputError (writing nothing) for any rejected input, including a
    condition or knockout mode outside the registries unless ``allow_unknown_names``.
    """
    out = check_output_folder(out)
    records = load_records(paths)
    warnings = check_names(records, allow_unknown=allow_unknown_names, allow_flag="--allow-unknown-names")
    runs = load_training_summaries(training)
    summary = {"records": record_counts(records),
               **summarize(records, baseline=baseline,
                           contrasts=None if contrasts is None else [tuple(c) for c in contrasts],
                           training=runs, declared_failed=[(c, int(s)) for c, s in failed_runs])}
    summary_text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    built = tables.build_tables(summary)
    rendered = {n: (t.to_latex(), t.to_html()) for n, t in built.items() if t is not None}

    result = AnalysisResult(summary, out, tables=list(rendered),
                            skipped_tables=[n for n, t in built.items() if t is None], warnings=warnings)
    made_out = not out.exists()
    staging = None
    try:
        try:
            output_folder(out)
            staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
        except OSError as err:
            raise InputError(f"--out {out}: cannot write in {out}: {err.strerror or err}") from None
        try:
            write_text(staging / "summary.json", summary_text)
            (staging / "tables").mkdir()
            for name, (tex, page) in rendered.items():
                write_text(staging / "tables" / f"{name}.tex", tex)
                write_text(staging / "tables" / f"{name}.html", page)
            result.figures = [p.name for p in figures.make_figures(summary, staging / "figures")]
        except OSError as err:  # e.g. a full disk: everything so far is in the staging folder
            raise InputError(f"--out {out}: cannot write the analysis ({err.strerror or err}); "
                             f"nothing in {out} was changed") from None
        result.kept = move_into_place(staging, out)
    except BaseException:
        if made_out:  # nothing of this analysis stays: not even the folder it made
            with suppress(OSError):
                if staging is not None:
                    shutil.rmtree(staging)
                out.rmdir()
        raise
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    return result


def move_into_place(made: Path, out: Path) -> list[str]:
    """Move the files the analysis made (``made``: summary.json, tables/, figures/) into ``out`` as a
    whole or not at all, replacing only files of the same names: anything else already in ``out``
    (a paper's hand-made figures) is kept, and returned. A folder where the analysis writes a file,
    and a link where it writes a folder, are refused before anything moves. Each file it replaces is
    set aside first; when a move fails, every one is put back and the new ones removed, and the
    error says so (or which files could not be put back, and where they are)."""
    files = [p.relative_to(made) for p in sorted(made.rglob("*")) if p.is_file()]
    for rel in files:
        for part in [*reversed(rel.parents[:-1]), rel]:
            target = out / part
            wants_dir = part != rel
            if wants_dir:
                refuse_link(target, "the analysis's files")
            if target.exists() and not target.is_symlink() and target.is_dir() != wants_dir:
                raise InputError(f"--out {out}: {target} is a {'file' if wants_dir else 'folder'} where the "
                                 f"analysis writes a {'folder' if wants_dir else 'file'}; move it away first")
    moves = _Moves(made, out)
    try:
        moves.backup = Path(tempfile.mkdtemp(prefix=BACKUP_PREFIX, dir=out))
        for rel in files:
            moves.place(rel)
    except BaseException as err:
        changed = moves.undo()
        if isinstance(err, OSError):
            where = (f" moving {err.filename} to {err.filename2}" if err.filename2 else
                     f" at {err.filename}" if err.filename else "")
            raise InputError(f"--out {out}: cannot move the analysis into place ({err.strerror or err}{where}); "
                             f"{changed}") from None
        raise
    shutil.rmtree(moves.backup, ignore_errors=True)
    ours = {out / rel for rel in files}
    return sorted(str(p.relative_to(out)) for name in OUTPUT_NAMES for p in [out / name, *(out / name).rglob("*")]
                  if p.is_file() and p not in ours)


@dataclass
class _Moves:
    """The moves of :func:`move_into_place` so far, and how to take them back."""

    made: Path
    out: Path
    backup: Path | None = None  # where the replaced files are set aside
    folders: list[Path] = field(default_factory=list)  # folders made in ``out``
    set_aside: list[Path] = field(default_factory=list)  # old files moved to ``backup`` (relative)
    placed: list[Path] = field(default_factory=list)  # new files moved into ``out`` (relative)

    def place(self, rel: Path) -> None:
        for part in reversed(rel.parents[:-1]):
            folder = self.out / part
            if not os.path.lexists(folder):
                folder.mkdir()
                self.folders.append(folder)
        target = self.out / rel
        if os.path.lexists(target):
            (self.backup / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(target, self.backup / rel)  # the name moves: a link is set aside, not followed
            self.set_aside.append(rel)
        os.replace(self.made / rel, target)
        self.placed.append(rel)

    def undo(self) -> str:
        """Put back what was moved; says what changed in ``out`` in the end."""
        old = set(self.set_aside)
        restored, removed, new_left, old_left = [], [], [], []
        for rel in reversed(self.placed):
            if rel not in old:  # no previous file: the new one goes
                try:
                    (self.out / rel).unlink()
                    removed.append(str(rel))
                except OSError:
                    new_left.append(str(rel))
        for rel in reversed(self.set_aside):  # over the new one, if it was placed
            try:
                os.replace(self.backup / rel, self.out / rel)
                restored.append(str(rel))
            except OSError:
                old_left.append(str(rel))
        for folder in reversed(self.folders):
            with suppress(OSError):
                folder.rmdir()
        if new_left or old_left:
            done = f"put back the previous {', '.join(sorted(restored))}; " if restored else ""
            left = [f"could not put back the previous {', '.join(sorted(old_left))}: {self.backup} holds them"] \
                if old_left else []
            left += [f"the new {', '.join(sorted(new_left))} could not be removed from {self.out}"] if new_left else []
            return f"{done}{'; '.join(left)}"
        if self.backup is not None:
            shutil.rmtree(self.backup, ignore_errors=True)
        if not self.placed and not self.set_aside:
            return f"nothing in {self.out} was changed"
        what = [f"put back the previous {', '.join(sorted(restored))}"] if restored else []
        what += [f"removed the new {', '.join(sorted(removed))}"] if removed else []
        return f"{' and '.join(what)}: {self.out} is as it was"


def format_report(result: AnalysisResult) -> str:
    """The short human summary printed to stdout."""
    s = result.summary
    lines = [f"warning: {w}" for w in result.warnings]
    if result.kept:
        lines.append(f"kept {len(result.kept)} file(s) in {result.out} that this analysis did not write: "
                     + ", ".join(result.kept[:5]) + (" ..." if len(result.kept) > 5 else ""))
    counts = s["records"]
    if counts["no_observation"]:
        lines.append(f"{counts['no_observation']} of {counts['episodes']} episodes ended before their first "
                     "observation (null min_ee_obj_dist): counted as failures, left out of the mean distances")
    if counts["invalid_placements"]:
        lines.append(f"{counts['invalid_placements']} layout placement(s) could not be made (displacement.valid "
                     "false): left out of n, the rates and the mean distances, counted per cell as invalid_placements")
    if any(c["trainable_parameters_by_seed"] for c in s["conditions"].values()):
        lines.append("trainable parameters (Table 1, from the training summaries): " + ", ".join(
            f"{name} {format_trainable(c)}" for name, c in s["conditions"].items()))
    elif s["conditions"]:
        lines.append("trainable parameters (Table 1): n/a, no training summaries (--training)")
    if s["training"]:
        lines.append("training fit (final L1, mean \u00b1 sd over seeds):")
        for name, t in s["training"].items():
            seeds = ", ".join(f"{seed}: {format_l1(g['final_l1'])}{'' if g['converged'] else ' (not converged)'}"
                              for seed, g in t["seeds"].items())
            label = "seed" if len(t["seeds"]) == 1 else "seeds"
            lines.append(f"  {name:<14} {format_mean_sd(t['mean_l1'], t['sd_l1']):<15} {label} {seeds}")
    if s["failed_runs"]:
        lines.append("failed runs (contrasts also reported with their seed excluded): " + ", ".join(
            f"{f['condition']} seed {f['seed']} ({' and '.join(f['sources'])})" for f in s["failed_runs"]))
    main = s["main"]
    if main:
        lines.append(f"main experiment (baseline {main['baseline']}):")
        baseline_contrasts = {c["a"]: c for c in main["contrasts"][:len(main["conditions"]) - 1]}
        for name, c in sorted(main["conditions"].items(), key=lambda kv: -kv[1]["rate_pct"]):
            vs = c["vs_baseline"]
            vs_txt = ("baseline" if vs is None else f"vs {main['baseline']} "
                      f"{format_wins_losses(vs['wins'], vs['losses'])}, p={format_p_value(vs['p'])}")
            if vs is not None and baseline_contrasts[name]["excluding_failed"]:
                vs_txt += f" ({format_excluded(baseline_contrasts[name]['excluding_failed'])})"
            err = f", {c['errors']} errored" if c["errors"] else ""
            lines.append(f"  {name:<14} {c['successes']:>4}/{c['n']:<4} {format_number(c['rate_pct']):>5}% "
                         f"[{format_number(c['wilson_pct'][0])}, {format_number(c['wilson_pct'][1])}]  {vs_txt}{err}")
        extra = main["contrasts"][len(main["conditions"]) - 1:]
        if extra:
            lines.append("contrasts:")
            for c in extra:
                excl = f" ({format_excluded(c['excluding_failed'])})" if c["excluding_failed"] else ""
                lines.append(f"  {c['a']} - {c['b']}: {format_number(c['diff_pp'])} pp, "
                             f"{format_wins_losses(c['wins'], c['losses'])}, p={format_p_value(c['p'])}{excl}")
        for c in main["skipped_contrasts"]:
            lines.append(f"skipped contrast {c['a']} - {c['b']}: {c['reason']}")
    else:
        lines.append("main experiment: no records (contrasts not computed)")
    for exp, label in (("frame", "angle"), ("layout", "shift")):
        if s[exp]:
            lines.append(f"{exp}:")
            for name, by in s[exp].items():
                cells = ", ".join(f"{lvl}: {g['successes']}/{g['n']}"
                                  + (f" ({g['invalid_placements']} invalid)" if g.get("invalid_placements") else "")
                                  for lvl, g in by.items())
                lines.append(f"  {name:<14} by {label}: {cells}")
    if s["fit"]:
        lines.append("closed-loop fit (first states of the own training demonstrations; held-out rate of the "
                     "main experiment):")
        for name, c in s["fit"]["conditions"].items():
            held = ("no main records" if c["heldout_rate_pct"] is None
                    else f"held-out {format_number(c['heldout_rate_pct'])}%")
            lines.append(f"  {name:<14} {c['successes']:>4}/{c['n']:<4} {format_number(c['rate_pct']):>5}%  {held}")
        lines += [f"warning: {w}" for w in fit_warnings(s)]
    if s["knockout"]:
        lines.append("knockout:")
        for name, by in s["knockout"].items():
            for mode, g in by.items():
                vs = g["vs_main"]
                vs_txt = ("no paired main records" if vs is None else
                          f"vs main {format_wins_losses(vs['wins'], vs['losses'])}, p={format_p_value(vs['p'])} "
                          f"over {g['paired_n']} keys")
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
