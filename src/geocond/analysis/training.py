"""The training-fit diagnostic (App. B) and the failed runs it identifies (Sec. 3.2).

A training summary is the ``summary.json`` that ``geocond train`` writes beside each policy; the
analysis reads its ``policy`` (the name its records carry as ``condition``; a summary without it
is named by its ``condition``), ``seed``, ``final_l1`` (plain L1 of the last logging interval),
``converged`` and, when present, ``converged_max_l1`` and ``trainable_parameters`` (Table 1's
count). A run with ``converged: false`` is a *failed run*. Records supplied without training
summaries (a study's supplement) declare their failed runs instead (``--failed-run b1:0``, config
``analysis.failed_runs``). Every contrast involving a failed run's condition is then also reported
with that seed left out of both conditions, as Sec. 3.2 does for b1 seed 0.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from geocond.errors import InputError
from geocond.records import key_str

SUMMARY_FILE = "summary.json"
FROM_TRAINING = "training summary"
FROM_DECLARED = "declared"


@dataclass(frozen=True)
class TrainingRun:
    """The fit of one trained (condition, seed) policy, as its training summary reports it."""

    condition: str
    seed: int
    final_l1: float  # may be NaN/inf: a diverged run (never converged)
    converged: bool
    converged_max_l1: float | None
    source: str
    trainable_parameters: int | None = None  # None: the summary does not give it


@dataclass(frozen=True)
class FailedRun:
    """A (condition, seed) whose training failed; ``sources`` says who said so."""

    condition: str
    seed: int
    sources: tuple[str, ...]


def _training_files(paths: Iterable[str | Path]) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(q for q in p.rglob(SUMMARY_FILE) if q.is_file())
            if not found:
                raise InputError(f"{p}: no {SUMMARY_FILE} (training summary) under this folder")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"{p}: no such training summary file or folder")
    return files


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def parse_training_summary(obj: object, where: str) -> TrainingRun:
    if not isinstance(obj, dict):
        raise InputError(f"{where}: a training summary must be a JSON object")

    def need(name: str, ok, expected: str):
        if name not in obj:
            raise InputError(f"{where}: training summary lacks field '{name}' ({expected})")
        if not ok(obj[name]):
            raise InputError(f"{where}: training summary field '{name}' must be {expected}, "
                             f"got {json.dumps(obj[name])}")
        return obj[name]

    # The run's name as its records have it: "policy" (the registry name, a condition or a state
    # policy); a state policy's "condition" is the model's (c0). Summaries without it: "condition".
    name_field = "policy" if "policy" in obj else "condition"
    condition = need(name_field, lambda v: isinstance(v, str) and v != "", "a non-empty string")
    seed = need("seed", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
                "an integer >= 0")
    final_l1 = need("final_l1", _is_number, "a number")
    converged = need("converged", lambda v: isinstance(v, bool), "a boolean (true/false)")
    threshold = obj.get("converged_max_l1")
    if threshold is not None and not (_is_number(threshold) and math.isfinite(threshold)):
        raise InputError(f"{where}: training summary field 'converged_max_l1' must be a finite "
                         f"number, got {json.dumps(threshold)}")
    trainable = obj.get("trainable_parameters")
    if trainable is not None and not (isinstance(trainable, int) and not isinstance(trainable, bool)
                                      and trainable >= 0):
        raise InputError(f"{where}: training summary field 'trainable_parameters' must be an integer >= 0, "
                         f"got {json.dumps(trainable)}")
    return TrainingRun(condition, seed, float(final_l1), converged,
                       None if threshold is None else float(threshold), where, trainable)


def load_training_summaries(paths: Iterable[str | Path]) -> list[TrainingRun]:
    """Read and validate training summaries (files, or folders searched for ``summary.json``);
    reject two summaries of the same (condition, seed), naming both files."""
    runs: list[TrainingRun] = []
    seen: dict[tuple[str, int], str] = {}
    for f in _training_files(paths):
        try:
            obj = json.loads(f.read_text(encoding="utf-8"))  # accepts NaN, as the trainer may write it
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(f"{f}: cannot read training summary: {err}") from err
        except json.JSONDecodeError as err:
            raise InputError(f"{f}: malformed JSON: {err.msg} (line {err.lineno})") from err
        run = parse_training_summary(obj, str(f))
        key = (run.condition, run.seed)
        if key in seen:
            raise InputError(f"{f}: second training summary of {run.condition} seed {run.seed}; "
                             f"first one is {seen[key]}")
        seen[key] = str(f)
        runs.append(run)
    return runs


def parse_failed_run(text: str) -> tuple[str, int]:
    """``"b1:0"`` -> ("b1", 0)."""
    condition, sep, seed = str(text).rpartition(":")
    if not sep or not condition or not seed.isdigit():
        raise InputError(f"--failed-run {text!r}: expected CONDITION:SEED, e.g. b1:0")
    return condition, int(seed)


def failed_runs(training: Sequence[TrainingRun], declared: Sequence[tuple[str, int]]) -> list[FailedRun]:
    """The runs that did not converge in their training summary, and the declared ones."""
    sources: dict[tuple[str, int], list[str]] = {}
    for run in training:
        if not run.converged:
            sources.setdefault((run.condition, run.seed), []).append(FROM_TRAINING)
    for condition, seed in declared:
        got = sources.setdefault((condition, int(seed)), [])
        if FROM_DECLARED not in got:
            got.append(FROM_DECLARED)
    return [FailedRun(c, s, tuple(src)) for (c, s), src in sources.items()]


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def summarize_training(runs: Sequence[TrainingRun], order: Sequence[str]) -> dict:
    """{COND: {"seeds": {SEED: {final_l1, converged, converged_max_l1}}, "n", "n_converged",
    "mean_l1", "sd_l1"}}, conditions in ``order``, seeds numerically. sd is the sample sd (n - 1),
    None for one seed; a non-finite L1 is null and makes the mean and sd null."""
    by_cond: dict[str, list[TrainingRun]] = {}
    for run in runs:
        by_cond.setdefault(run.condition, []).append(run)
    out = {}
    for c in order:
        group = sorted(by_cond[c], key=lambda r: r.seed)
        values = [r.final_l1 for r in group]
        finite = all(math.isfinite(v) for v in values)
        out[c] = {
            "seeds": {key_str(r.seed): {"final_l1": _finite_or_none(r.final_l1), "converged": r.converged,
                                        "converged_max_l1": r.converged_max_l1} for r in group},
            "n": len(group),
            "n_converged": sum(r.converged for r in group),
            "mean_l1": statistics.fmean(values) if finite else None,
            "sd_l1": statistics.stdev(values) if finite and len(values) > 1 else None,
        }
    return out


def summarize_failed(runs: Sequence[FailedRun], order: Sequence[str]) -> list[dict]:
    rank = {c: i for i, c in enumerate(order)}
    ordered = sorted(runs, key=lambda r: (rank.get(r.condition, len(rank)), r.condition, r.seed))
    return [{"condition": r.condition, "seed": r.seed, "sources": list(r.sources)} for r in ordered]
