"""From validated records to the ``summary.json`` structure (see ``summarize``)."""

from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Mapping, Sequence

from geocond.analysis import stats
from geocond.analysis.training import FROM_DECLARED, FailedRun, TrainingRun, failed_runs, summarize_failed, summarize_training
from geocond.conditions import CONDITIONS, STUDY_CONTRASTS
from geocond.errors import InputError
from geocond.features import FEATURE_DIMS
from geocond.records import EpisodeRecord, key_str
from geocond.stages import STAGES


def _ordered(values: Iterable) -> list:
    """Unique values in order of first appearance."""
    return list(dict.fromkeys(values))


def condition_order(names: Iterable[str]) -> list[str]:
    """The study's conditions in registry order (Table 1, the condition matrix), then any others in
    order of first appearance: the summary does not depend on the order the record files were read in."""
    names = _ordered(names)
    known = [c for c in CONDITIONS if c in names]
    return known + [c for c in names if c not in CONDITIONS]


def _sort_levels(values: Iterable) -> list:
    """Numbers numerically; strings (knockout modes) in order of first appearance."""
    values = _ordered(values)
    if all(isinstance(v, (int, float)) for v in values):
        return sorted(values)
    return values


def group_stats(recs: Sequence[EpisodeRecord]) -> dict:
    """successes, n, rate_pct, stages_pct, mean_min_dist_m, errors of a group of records.
    The mean distance is over the episodes that observed the scene (None if none did); the rates
    are None for an empty group (a layout cell whose every placement was invalid)."""
    n = len(recs)
    k = sum(r.success for r in recs)
    dists = [r.min_ee_obj_dist for r in recs if r.min_ee_obj_dist is not None]
    return {
        "successes": k,
        "n": n,
        "rate_pct": k / n * 100.0 if n else None,
        "stages_pct": {s: sum(r.stage(s) for r in recs) / n * 100.0 if n else None for s in STAGES},
        "mean_min_dist_m": sum(dists) / len(dists) if dists else None,
        "errors": sum(r.errored for r in recs),
    }


def invalid_placement(rec: EpisodeRecord) -> bool:
    """A layout placement that could not be made (``displacement.valid: false``,
    :meth:`geocond.sim.displace.Displacement.to_dict`): recorded as a failure without a rollout,
    with the undisplaced start distance. The analysis leaves it out of n and of the distance means
    and counts it per cell as ``invalid_placements``."""
    disp = rec.extra.get("displacement")
    return isinstance(disp, dict) and disp.get("valid") is False


def _success_counts(success: Mapping[tuple, bool], keys: Sequence[tuple]) -> dict:
    """successes, n and rate_pct of one condition over ``keys`` (rate None without keys)."""
    k = sum(bool(success[key]) for key in keys)
    return {"successes": k, "n": len(keys), "rate_pct": k / len(keys) * 100.0 if keys else None}


def _fmt_key(k: tuple[int, int, int]) -> str:
    return f"seed={k[0]} task={k[1]} episode={k[2]}"


def check_pairing(a: str, b: str, by_cond: dict[str, dict[tuple, EpisodeRecord]], label: str) -> None:
    """Both conditions of a contrast must hold exactly the same (seed, task, episode) keys."""
    ka, kb = by_cond[a], by_cond[b]
    for have, lack in ((a, b), (b, a)):
        missing = sorted(set(by_cond[have]) - set(by_cond[lack]))
        if missing:
            first = missing[0]
            more = f" (and {len(missing) - 1} more key(s))" if len(missing) > 1 else ""
            raise InputError(
                f"incomplete pairing in contrast {label}: condition '{lack}' lacks the main-experiment "
                f"key {_fmt_key(first)} that '{have}' has at {by_cond[have][first].source}{more}"
            )
    assert ka.keys() == kb.keys()


def _check_declared_failed(failed: Sequence[FailedRun], by_cond: dict[str, dict[tuple, EpisodeRecord]],
                           conditions: list[str]) -> None:
    """A declared failed run must name a condition and seed of the main records (a typo would
    otherwise exclude nothing, silently)."""
    for f in failed:
        if FROM_DECLARED not in f.sources:
            continue
        if f.condition not in by_cond:
            raise InputError(
                f"--failed-run {f.condition}:{f.seed}: condition '{f.condition}' has no main-experiment "
                f"records (conditions present: {', '.join(conditions)})"
            )
        seeds = sorted({k[0] for k in by_cond[f.condition]})
        if f.seed not in seeds:
            raise InputError(
                f"--failed-run {f.condition}:{f.seed}: condition '{f.condition}' has no main-experiment "
                f"records of seed {f.seed} (seeds present: {', '.join(map(str, seeds))})"
            )


def summarize_main(recs: Sequence[EpisodeRecord], baseline: str, extra: Sequence[tuple[str, str]] | None,
                   failed: Sequence[FailedRun] = ()) -> dict:
    """``extra`` None: the study's contrasts (geocond.conditions.STUDY_CONTRASTS) whose two
    conditions have records, the others listed under ``skipped_contrasts``; a given list must be
    complete. Each contrast involving a failed run's condition also gets ``excluding_failed``:
    the test with the failed seeds left out of both conditions, and under ``conditions`` each
    condition's successes, n and rate over the keys left (None when no failed run applies). Each
    condition has its successes per (seed, task) cell (``cells``) and per seed (``per_seed``)."""
    by_cond: dict[str, dict[tuple, EpisodeRecord]] = {}
    for r in recs:
        by_cond.setdefault(r.condition, {})[r.pair_key] = r
    conditions = condition_order(by_cond)
    if baseline not in by_cond:
        raise InputError(
            f"--baseline {baseline}: condition '{baseline}' has no main-experiment records "
            f"(conditions present: {', '.join(conditions)})"
        )
    _check_declared_failed(failed, by_cond, conditions)
    skipped = []
    if extra is None:
        extra = []
        for a, b in STUDY_CONTRASTS:
            missing = [c for c in (a, b) if c not in by_cond]
            if missing:
                skipped.append({"a": a, "b": b, "reason": f"no main-experiment records of {', '.join(missing)}"})
            else:
                extra.append((a, b))
    for a, b in extra:
        for c in (a, b):
            if c not in by_cond:
                raise InputError(
                    f"--contrast {a} {b}: condition '{c}' has no main-experiment records "
                    f"(conditions present: {', '.join(conditions)})"
                )
    pairs = [(c, baseline, f"{c} vs {baseline} (baseline)") for c in conditions if c != baseline]
    pairs += [(a, b, f"--contrast {a} {b}") for a, b in extra]
    for a, b, label in pairs:
        check_pairing(a, b, by_cond, label)

    success = {c: {k: r.success for k, r in m.items()} for c, m in by_cond.items()}
    out_conditions = {}
    for c in conditions:
        g = group_stats(list(by_cond[c].values()))
        cells: dict[tuple[int, int], int] = defaultdict(int)
        per_seed: dict[int, list[int]] = {}
        for k in sorted(by_cond[c]):
            cells[(k[0], k[1])] += by_cond[c][k].success
            seed = per_seed.setdefault(k[0], [0, 0])
            seed[0] += by_cond[c][k].success
            seed[1] += 1
        vs = None
        if c != baseline:
            wins, losses = stats.paired_counts(success[c], success[baseline])
            vs = {"wins": wins, "losses": losses, "p": stats.mcnemar_p(wins, losses)}
        out_conditions[c] = {
            "successes": g["successes"],
            "n": g["n"],
            "rate_pct": g["rate_pct"],
            "wilson_pct": stats.wilson_pct(g["successes"], g["n"]),
            "vs_baseline": vs,
            "stages_pct": g["stages_pct"],
            "cells": {f"{key_str(s)}/{key_str(t)}": v for (s, t), v in cells.items()},
            "per_seed": {key_str(s): {"successes": k, "n": n} for s, (k, n) in per_seed.items()},
            "errors": g["errors"],
        }
    failed_seeds: dict[str, set[int]] = defaultdict(set)
    for f in failed:
        failed_seeds[f.condition].add(f.seed)
    contrasts = []
    for a, b, _label in pairs:
        cs = stats.contrast_stats(success[a], success[b])
        keys = sorted(success[a])
        excluded = (failed_seeds[a] | failed_seeds[b]) & {k[0] for k in keys}
        without = None
        if excluded:
            without = stats.paired_test_without_seeds(success[a], success[b], keys, excluded)
            rest = [k for k in keys if k[0] not in excluded]
            # each condition's own count over the keys left (Sec. 3.2: "b1 scores 10/60 (16.7%)")
            without["conditions"] = {a: _success_counts(success[a], rest), b: _success_counts(success[b], rest)}
        contrasts.append({
            "a": a,
            "b": b,
            "wins": cs["wins"],
            "losses": cs["losses"],
            "p": cs["p"],
            "diff_pp": cs["diff_pp"],
            "detectable_diff_pp": cs["detectable_diff_pp"],
            "per_seed_pp": {key_str(s): v for s, v in cs["per_seed_pp"].items()},
            "loso": {key_str(s): v for s, v in cs["loso"].items()},
            "loso_range_pp": cs["loso_range_pp"],
            "without_task_pp": {key_str(t): v for t, v in cs["without_task_pp"].items()},
            "cell_signs": cs["cell_signs"],
            "excluding_failed": without,
            "seed_level": _seed_level(success[a], success[b], keys),
        })
    return {"baseline": baseline, "conditions": out_conditions, "contrasts": contrasts,
            "skipped_contrasts": skipped}


def _seed_level(a: Mapping[tuple, bool], b: Mapping[tuple, bool], keys: Sequence[tuple]) -> dict:
    """:func:`geocond.analysis.stats.seed_level_test` with string seed keys."""
    out = stats.seed_level_test(a, b, keys)
    out["per_seed_pp"] = {key_str(s): v for s, v in out["per_seed_pp"].items()}
    return out


def summarize_levels(recs: Sequence[EpisodeRecord], placements: bool = False) -> dict:
    """Frame / layout: {COND: {LEVEL: group stats}} with levels sorted numerically.

    ``placements`` (the layout diagnostic): an invalid placement (:func:`invalid_placement`) is
    left out of n, the rates and the distance mean; each cell counts them in
    ``invalid_placements``, and per task (numerically) in ``invalid_placements_by_task``."""
    groups: dict[str, dict] = {}
    for r in recs:
        groups.setdefault(r.condition, {}).setdefault(r.level, []).append(r)
    out = {}
    for c, by_level in groups.items():
        out[c] = {}
        for lvl in _sort_levels(by_level):
            cell = by_level[lvl]
            invalid = [r for r in cell if placements and invalid_placement(r)]
            g = group_stats([r for r in cell if not (placements and invalid_placement(r))])
            out[c][key_str(lvl)] = {
                "successes": g["successes"],
                "n": g["n"],
                "rate_pct": g["rate_pct"],
                "stages_pct": g["stages_pct"],
                "mean_min_dist_m": g["mean_min_dist_m"],
                "errors": g["errors"],
            }
            if placements:
                out[c][key_str(lvl)].update(
                    invalid_placements=len(invalid),
                    invalid_placements_by_task={key_str(t): sum(r.task == t for r in invalid)
                                                for t in sorted({r.task for r in cell})})
    return out


def summarize_conditions(names: Iterable[str], training: Sequence[TrainingRun]) -> dict:
    """Table 1, the condition matrix: per registered condition among ``names`` (registry order;
    state policies and unregistered names have no row), what :data:`geocond.conditions.CONDITIONS`
    says it feeds where, and its trainable-parameter count from the training summaries
    (``trainable_parameters``): ``trainable_parameters_by_seed`` and, where every seed agrees,
    ``trainable_parameters`` (None without a summary that gives it)."""
    counts: dict[str, dict[str, int]] = defaultdict(dict)
    for run in sorted(training, key=lambda r: r.seed):
        if run.trainable_parameters is not None:
            counts[run.condition][key_str(run.seed)] = run.trainable_parameters
    out = {}
    for name in condition_order(n for n in names if n in CONDITIONS):
        c = CONDITIONS[name]
        by_seed = counts.get(name, {})
        distinct = set(by_seed.values())
        out[name] = {
            "pathway": c.pathway,
            "content": c.content,
            "role": c.role,
            "token_features": c.token_features,
            "token_features_dim": FEATURE_DIMS[c.token_features] if c.token_features else None,
            "token_embed_dim": c.token_embed_dim,
            "gate_features": c.gate_features,
            "gate_features_dim": FEATURE_DIMS[c.gate_features] if c.gate_features else None,
            "shuffle_gate_features_in_training": c.shuffle_gate_features_in_training,
            "trainable_parameters": distinct.pop() if len(distinct) == 1 else None,
            "trainable_parameters_by_seed": by_seed,
        }
    return out


def summarize_fit(recs: Sequence[EpisodeRecord], main: Sequence[EpisodeRecord]) -> dict:
    """The closed-loop fit check: per condition, the policies' success on their own training states
    (``cells``: per seed/task, successes and n) beside the same condition's held-out rate, and
    ``not_fitting``: every (condition, seed) policy that failed all of its own training states of
    some task ({} without fit records)."""
    if not recs:
        return {}
    heldout: dict[str, list[EpisodeRecord]] = defaultdict(list)
    for r in main:
        heldout[r.condition].append(r)
    groups: dict[str, dict[tuple, list[EpisodeRecord]]] = {}
    for r in recs:
        groups.setdefault(r.condition, {}).setdefault((r.seed, r.task), []).append(r)
    conditions, not_fitting = {}, []
    for c in condition_order(groups):
        cells = {k: groups[c][k] for k in sorted(groups[c])}
        g = group_stats([r for cell in cells.values() for r in cell])
        conditions[c] = {
            "successes": g["successes"], "n": g["n"], "rate_pct": g["rate_pct"],
            "stages_pct": g["stages_pct"], "mean_min_dist_m": g["mean_min_dist_m"], "errors": g["errors"],
            "cells": {f"{key_str(s)}/{key_str(t)}": {"successes": sum(r.success for r in cell), "n": len(cell)}
                      for (s, t), cell in cells.items()},
            "heldout_rate_pct": group_stats(heldout[c])["rate_pct"] if heldout.get(c) else None,
        }
        for seed in _ordered(s for s, _ in cells):
            failed = [t for (s, t), cell in cells.items() if s == seed and not any(r.success for r in cell)]
            if failed:
                not_fitting.append({"condition": c, "seed": seed, "tasks": failed})
    return {"conditions": conditions, "not_fitting": not_fitting}


def fit_warnings(summary: dict) -> list[str]:
    """One line per policy that failed all of its own training states of a task (summary["fit"])."""
    lines = []
    for p in (summary.get("fit") or {}).get("not_fitting", []):
        cells = summary["fit"]["conditions"][p["condition"]]["cells"]
        counts = [cells[f"{key_str(p['seed'])}/{key_str(t)}"] for t in p["tasks"]]
        tasks = ", ".join(f"task {t} ({c['successes']}/{c['n']})" for t, c in zip(p["tasks"], counts))
        lines.append(f"policy {p['condition']} seed {p['seed']} failed its own training states of {tasks}: "
                     "it did not fit them, so its held-out failures there say nothing about generalisation")
    return lines


def summarize_knockout(recs: Sequence[EpisodeRecord], main: Sequence[EpisodeRecord]) -> dict:
    """{COND: {MODE: ...}}; ``vs_main`` pairs with the same condition's main records on shared keys."""
    main_success: dict[str, dict[tuple, bool]] = {}
    for r in main:
        main_success.setdefault(r.condition, {})[r.pair_key] = r.success
    groups: dict[str, dict[str, list[EpisodeRecord]]] = {}
    for r in recs:
        groups.setdefault(r.condition, {}).setdefault(r.level, []).append(r)
    out = {}
    for c, by_mode in groups.items():
        out[c] = {}
        for mode, group in by_mode.items():  # modes in order of first appearance
            g = group_stats(group)
            ko = {r.pair_key: r.success for r in group}
            ref = main_success.get(c, {})
            shared = sorted(set(ko) & set(ref))
            vs = stats.paired_test(ko, ref, shared) if shared else None
            out[c][mode] = {
                "successes": g["successes"],
                "n": g["n"],
                "rate_pct": g["rate_pct"],
                "wilson_pct": stats.wilson_pct(g["successes"], g["n"]),
                "stages_pct": g["stages_pct"],
                "mean_min_dist_m": g["mean_min_dist_m"],
                "errors": g["errors"],
                "paired_n": len(shared),
                "vs_main": vs,
            }
    return out


def summarize(records: Sequence[EpisodeRecord], baseline: str = "c0",
              contrasts: Sequence[tuple[str, str]] | None = None,
              training: Sequence[TrainingRun] = (), declared_failed: Sequence[tuple[str, int]] = ()) -> dict:
    """The summary.json structure. ``contrasts`` None runs the study's (see ``summarize_main``).
    Raises InputError for a missing baseline/contrast condition, incomplete pairing or a declared
    failed run the main records lack. ``main`` is None when there are no main records (contrasts
    then unused); ``conditions`` is Table 1 (:func:`summarize_conditions`); ``layout`` leaves
    invalid placements out (:func:`summarize_levels`); ``fit`` is the closed-loop fit check
    (:func:`summarize_fit`); ``training`` ({} without summaries) is App. B's fit table;
    ``failed_runs`` lists the runs whose seed the contrasts also report excluded."""
    by_exp: dict[str, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        by_exp[r.experiment].append(r)
    main = by_exp.get("main", [])
    failed = failed_runs(training, declared_failed)
    train_order = condition_order(r.condition for r in training)
    return {
        "main": summarize_main(main, baseline, None if contrasts is None else list(contrasts), failed)
        if main else None,
        "conditions": summarize_conditions([*(r.condition for r in records), *(r.condition for r in training)],
                                           training),
        "frame": summarize_levels(by_exp.get("frame", [])),
        "layout": summarize_levels(by_exp.get("layout", []), placements=True),
        "fit": summarize_fit(by_exp.get("fit", []), main),
        "knockout": summarize_knockout(by_exp.get("knockout", []), main),
        "training": summarize_training(training, train_order),
        "failed_runs": summarize_failed(failed, condition_order([*train_order, *(f.condition for f in failed)])),
    }
