"""LaTeX (booktabs, ready to ``\\input``) and HTML renderings of the paper's tables, titled with
the paper's numbering: Table 1 ``conditions``, Table 2 ``main``, Table 3 ``sensitivity``, Table 4
``layout``, App. B ``training``, App. C ``cells``, Sec. 3.3 ``frame``; ``knockout`` and ``fit`` are
beyond the paper.

Each builder returns a :class:`geocond.analysis.latex.Table` (or None when its experiment has no
records), whose cells :mod:`geocond.analysis.latex` formats and renders.
"""

from __future__ import annotations

from geocond.analysis.latex import (
    ARROW,
    DAGGER,
    DASH,
    MINUS,
    NONE,
    NOT_FINITE,
    PLUS_MINUS,
    Table,
    format_count,
    format_l1,
    format_mean_sd,
    format_number,
    format_p_value,
    format_parameters,
    format_percent,
    format_rate,
    format_seeds,
    format_trainable,
    format_wins_losses,
)
from geocond.stages import STAGES


def _sorted_seeds_tasks(main: dict) -> tuple[list[str], list[str]]:
    seeds, tasks = set(), set()
    for c in main["conditions"].values():
        for cell in c["cells"]:
            s, t = cell.split("/")
            seeds.add(s)
            tasks.add(t)
    return sorted(seeds, key=float), sorted(tasks, key=float)


def _pathway_text(c: dict) -> str:
    return {"none": NONE, "tokens": "tokens", "decay_gate": "decay gate"}.get(c["pathway"], c["pathway"])


def _feeds_text(c: dict) -> str:
    """What a condition feeds where (Table 1's route), from the registry's fields."""
    if c["token_features"]:
        via = (f" via Linear {c['token_features_dim']}{ARROW}{c['token_embed_dim']} + GELU"
               if c["token_embed_dim"] else "")
        return f"{c['token_features']} ({c['token_features_dim']}-d){via} into the input projection"
    if c["gate_features"]:
        shuffled = "; permuted in time in training" if c["shuffle_gate_features_in_training"] else ""
        return f"{c['gate_features']} ({c['gate_features_dim']}-d) into every GDN decay gate (Eq. 1){shuffled}"
    return NONE


def conditions_table(summary: dict) -> Table | None:
    """Table 1, the condition matrix: per condition its pathway, content and role (the registry),
    what it feeds where, and its trainable-parameter count from the training summaries."""
    conditions = summary["conditions"]
    if not conditions:
        return None
    rows = []
    for name, c in conditions.items():
        rows.append([name, _pathway_text(c), c["content"], c["role"], _feeds_text(c), format_trainable(c)])
    counts = [n for c in conditions.values() for n in c["trainable_parameters_by_seed"].values()]
    missing = [name for name, c in conditions.items() if not c["trainable_parameters_by_seed"]]
    notes = []
    if counts:
        spread = (max(counts) - min(counts)) / min(counts) * 100.0 if min(counts) else 0.0
        notes.append(f"Trainable parameters as the runs' training summaries report them "
                     f"(trainable_parameters): {format_parameters(min(counts))}{DASH}"
                     f"{format_parameters(max(counts))}, within {format_number(spread, 2)}% of each other.")
    if missing:
        why = ("no training summaries were given (geocond analyze --training), and records alone do not carry "
               "it" if not counts else "none of their training summaries gives trainable_parameters")
        notes.append(f"{NOT_FINITE}: the count is read from each run's training summary; for "
                     f"{', '.join(missing)} {why}.")
    return Table("conditions", ["condition", "pathway", "content", "role", "feeds", "trainable"], rows,
                 "lllllr", notes=notes,
                 title="Table 1. Condition matrix: pathway, content, role, what each condition feeds where, "
                       "and its trainable-parameter count.")


def main_table(summary: dict) -> Table | None:
    """Table 2: condition, success k/n, rate [Wilson], wins-losses and p vs baseline; rate desc."""
    main = summary["main"]
    if not main:
        return None
    conds = sorted(main["conditions"].items(), key=lambda kv: -kv[1]["rate_pct"])
    # Contrasts vs the baseline that a failed run touches carry a dagger; the footnote gives every
    # contrast a failed run touches with the failed seeds left out of both conditions, and each
    # condition's count over the keys left (Table 2's footnote and Sec. 3.2 for b1 seed 0).
    excluded = {c["a"]: c["excluding_failed"] for c in main["contrasts"][:len(main["conditions"]) - 1]
                if c["excluding_failed"]}
    rows = []
    for name, c in conds:
        vs = c["vs_baseline"]
        rows.append([
            name if name != main["baseline"] else f"{name} (baseline)",
            f"{c['successes']}/{c['n']}",
            format_rate(c["rate_pct"], c["wilson_pct"]),
            NONE if vs is None else f"{format_wins_losses(vs['wins'], vs['losses'])}, {format_p_value(vs['p'])}"
                                    + (DAGGER if name in excluded else ""),
        ])
    notes = []
    # every contrast a failed run touches: those vs the baseline in the table's order, then the others
    rank = {name: i for i, (name, _) in enumerate(conds)}
    baseline_contrasts = main["contrasts"][:len(main["conditions"]) - 1]
    touched, seen = [], set()
    for c in (sorted(baseline_contrasts, key=lambda c: rank[c["a"]])
              + main["contrasts"][len(main["conditions"]) - 1:]):
        if c["excluding_failed"] and (c["a"], c["b"]) not in seen:
            seen.add((c["a"], c["b"]))
            touched.append(c)
    if touched:
        failed = ", ".join(f"{f['condition']} seed {f['seed']}" for f in summary["failed_runs"]
                           if f["condition"] in main["conditions"])
        by_seeds: dict[tuple, list[str]] = {}
        for c in touched:
            ex = c["excluding_failed"]
            if ex["paired_n"]:
                (a, ca), (b, cb) = ex["conditions"].items()
                part = (f"{a} scores {format_count(ca)} and {b} {format_count(cb)}: {a} vs. {b} is "
                        f"{format_wins_losses(ex['wins'], ex['losses'])}, p = {format_p_value(ex['p'])}")
            else:
                part = f"{c['a']} vs. {c['b']} has no keys left"
            by_seeds.setdefault(tuple(ex["seeds"]), []).append(part)
        sentences = [f"Excluding {format_seeds(list(seeds))} from both conditions, {'; '.join(parts)}."
                     for seeds, parts in by_seeds.items()]
        notes.append(f"{DAGGER}Training did not converge for {failed}. " + " ".join(sentences))
    return Table("main", ["condition", "success", "rate [Wilson interval]",
                          "vs. baseline (wins\u2013losses, p)"], rows, "lccc", notes=notes,
                 title="Table 2. Held-out success and paired exact McNemar tests vs. the baseline over identical "
                       "(seed, task, episode) keys.")


def sensitivity_table(summary: dict) -> Table | None:
    """Table 3: per contrast, per-seed differences, LOSO range, difference without each task."""
    main = summary["main"]
    if not main or not main["contrasts"]:
        return None
    seeds, tasks = _sorted_seeds_tasks(main)
    rows = []
    seen = set()
    for c in main["contrasts"]:
        label = f"{c['a']} {MINUS} {c['b']}"
        if label in seen:
            continue
        seen.add(label)
        rng = c["loso_range_pp"]
        rows.append(
            [label]
            + [format_number(c["per_seed_pp"][s]) if s in c["per_seed_pp"] else NONE for s in seeds]
            + [NONE if rng is None else f"[{format_number(rng[0])}, {format_number(rng[1])}]"]
            + [format_number(c["without_task_pp"][t]) if t in c["without_task_pp"] else NONE for t in tasks]
        )
    cols = (["contrast"] + [f"seed {s}" for s in seeds] + ["LOSO range"]
            + [f"without task {t}" for t in tasks])
    return Table("sensitivity", cols, rows, "l" + "r" * len(seeds) + "c" + "r" * len(tasks),
                 title="Table 3. Exploratory success differences (percentage points): per seed, "
                       "leave-one-seed-out (LOSO) range, and without each task.")


def seeds_table(summary: dict) -> Table | None:
    """Beyond the paper: each contrast with the training seed as the unit, beside Table 2's McNemar
    test over pairs (``seed_level`` in summary.json, :func:`geocond.analysis.stats.seed_level_test`)."""
    main = summary["main"]
    if not main or not main["contrasts"]:
        return None
    rows = []
    seen = set()
    for c in main["contrasts"]:
        label = f"{c['a']} {MINUS} {c['b']}"
        sl = c.get("seed_level")
        if label in seen or sl is None:
            continue
        seen.add(label)
        ci = sl["interval_pp"]
        rows.append([
            label,
            format_number(c["diff_pp"]),
            f"{format_wins_losses(c['wins'], c['losses'])}, {format_p_value(c['p'])}",
            str(sl["n_seeds"]),
            format_number(sl["sd_pp"]),
            NONE if ci is None else f"[{format_number(ci[0])}, {format_number(ci[1])}]",
            f"{format_p_value(sl['p'])} ({DASH if sl['min_attainable_p'] is None else format_p_value(sl['min_attainable_p'])})",
        ])
    return Table("seeds", ["contrast", "difference", "McNemar over pairs (wins\u2013losses, p)", "seeds",
                           "sd over seeds", "95% t interval over seeds", "sign-flip p (smallest possible)"],
                 rows, "lrcrrcc",
                 notes=["Beyond the paper. The seed is the unit: one difference per seed, tested by exact "
                        "sign flips; the smallest possible p is 2/2^seeds."],
                 title="Seed-level tests. Differences in percentage points, with the training seed as the unit.")


def cells_table(summary: dict) -> Table | None:
    """Appendix C: successes per (seed, task) cell, grouped by seed, with the totals per seed
    (App. C's "c2: 13/12/6") and over all seeds."""
    main = summary["main"]
    if not main:
        return None
    seeds, tasks = _sorted_seeds_tasks(main)
    rows = []
    for name, c in main["conditions"].items():
        row = [name]
        for s in seeds:
            row += [str(c["cells"][f"{s}/{t}"]) if f"{s}/{t}" in c["cells"] else NONE for t in tasks]
        row += [str(c["per_seed"][s]["successes"]) if s in c["per_seed"] else NONE for s in seeds]
        rows.append(row + [str(c["successes"])])
    cols = ["condition"] + [f"t{t}" for _ in seeds for t in tasks] + [f"seed {s}" for s in seeds] + ["all"]
    groups = [("", 1)] + [(f"seed {s}", len(tasks)) for s in seeds] + [("total", len(seeds) + 1)]
    align = "l" + "".join("c" * len(tasks) + "|" for _ in seeds) + "c" * len(seeds) + "c"
    return Table("cells", cols, rows, align, groups,
                 title="App. C. Successes per (seed, task) cell, with the totals per seed and over all seeds.")


def layout_table(summary: dict) -> Table | None:
    """Table 4: success, reach %, mean min EE-object distance per shift, over the valid placements;
    where any placement could not be made, a fourth group counts those left out per cell."""
    layout = summary["layout"]
    if not layout:
        return None
    shifts = sorted({s for by in layout.values() for s in by}, key=float)
    ns = {g["n"] for by in layout.values() for g in by.values()}
    common_n = ns.pop() if len(ns) == 1 else None
    invalid = sum(g.get("invalid_placements", 0) for by in layout.values() for g in by.values())
    rows = []
    for name, by in layout.items():
        succ = [NONE if s not in by else (str(by[s]["successes"]) if common_n
                                          else f"{by[s]['successes']}/{by[s]['n']}") for s in shifts]
        reach = [format_percent(by[s]["stages_pct"]["reach"]) if s in by else NONE for s in shifts]
        dist = [format_number(by[s]["mean_min_dist_m"], 3) if s in by else NONE for s in shifts]
        rejected = [str(by[s].get("invalid_placements", 0)) if s in by else NONE for s in shifts] if invalid else []
        rows.append([name] + succ + reach + dist + rejected)
    k = len(shifts)
    groups = [("", 1), (f"success /{common_n}" if common_n else "success", k), ("reach %", k),
              ("min EE\u2013obj (m)", k)] + ([("invalid placements", k)] if invalid else [])
    cols = ["condition"] + [f"{s} cm" for s in shifts] * (len(groups) - 1)
    align = "l" + "|".join("c" * k for _ in groups[1:])
    if invalid:
        notes = [f"{invalid} placement{'s' if invalid != 1 else ''} could not be made (the displaced object "
                 "would interpenetrate another or slide while settling: displacement.valid false in the "
                 "records). Each is recorded as a failure without a rollout; here it is left out of n, of the "
                 "reach rate and of the distance mean, and counted under invalid placements."]
    else:
        notes = ["Every placement could be made (no invalid placement left out)."]
    return Table("layout", cols, rows, align, groups, notes=notes,
                 title="Table 4. Physical layout shift: success, reach and mean minimum end-effector\u2013object "
                       "distance per shift, over the valid placements.")


def frame_table(summary: dict) -> Table | None:
    """Sec. 3.3: per condition and angle, success, stage rates, mean min distance."""
    frame = summary["frame"]
    if not frame:
        return None
    rows, breaks = [], set()
    for name, by in frame.items():
        breaks.add(len(rows))
        for i, (angle, g) in enumerate(by.items()):
            rows.append([name if i == 0 else "", angle, f"{g['successes']}/{g['n']}"]
                        + [format_percent(g["stages_pct"][s]) for s in STAGES]
                        + [format_number(g["mean_min_dist_m"], 3)])
    cols = ["condition", "angle (deg)", "success"] + [f"{s} %" for s in STAGES] + ["min EE\u2013obj (m)"]
    return Table("frame", cols, rows, "lrc" + "r" * len(STAGES) + "c", midrules_before=breaks,
                 title="Sec. 3.3. Frame relabeling: success, stage rates and mean minimum end-effector\u2013object "
                       "distance per state-only policy and angle.")


def knockout_table(summary: dict) -> Table | None:
    """Gate knockout: per condition and mode, success, rate, reach, distance, paired vs main."""
    ko = summary["knockout"]
    if not ko:
        return None
    rows, breaks = [], set()
    for name, by in ko.items():
        breaks.add(len(rows))
        for i, (mode, g) in enumerate(by.items()):
            vs = g["vs_main"]
            rows.append([
                name if i == 0 else "", mode, f"{g['successes']}/{g['n']}",
                format_rate(g["rate_pct"], g["wilson_pct"]), format_percent(g["stages_pct"]["reach"]),
                format_number(g["mean_min_dist_m"], 3),
                NONE if vs is None else f"{format_wins_losses(vs['wins'], vs['losses'])}, {format_p_value(vs['p'])}",
                NONE if vs is None else format_number(vs["diff_pp"]),
                str(g["paired_n"]),
            ])
    cols = ["condition", "knockout", "success", "rate [Wilson interval]", "reach %",
            "min EE\u2013obj (m)", "vs. main (wins\u2013losses, p)", "diff (pp)", "paired n"]
    return Table("knockout", cols, rows, "llccrcccr", midrules_before=breaks,
                 title="Gate knockout (beyond the paper): success with the gate adapter's input replaced, "
                       "paired with the same condition's main rollouts.")


def fit_table(summary: dict) -> Table | None:
    """The closed-loop fit check (beyond the paper): successes on each policy's own training
    states per (seed, task), a dagger where it failed all of them, beside the held-out rate."""
    fit = summary["fit"]
    if not fit:
        return None
    seeds, tasks = _sorted_seeds_tasks(fit)  # its cells are keyed "seed/task", as the main ones
    rows = []
    for name, c in fit["conditions"].items():
        row = [name]
        for s in seeds:
            for t in tasks:
                cell = c["cells"].get(f"{s}/{t}")
                row.append(NONE if cell is None else
                           f"{cell['successes']}/{cell['n']}" + ("" if cell["successes"] else DAGGER))
        held = c["heldout_rate_pct"]
        rows.append(row + [f"{c['successes']}/{c['n']}", format_number(c["rate_pct"]),
                           NONE if held is None else format_number(held)])
    cols = ["condition"] + [f"t{t}" for _ in seeds for t in tasks] + ["own states", "fit %", "held-out %"]
    groups = [("", 1)] + [(f"seed {s}", len(tasks)) for s in seeds] + [("", 3)]
    align = "l" + "".join("c" * len(tasks) + "|" for _ in seeds) + "ccc"
    notes = ["Closed-loop success of each policy rolled out from the first simulator state of its own "
             "training demonstrations, beside the held-out rate of the main experiment."]
    if fit["not_fitting"]:
        notes.append(f"{DAGGER}The policy failed all of its own training states of this task: it did not fit "
                     "them, so its held-out failures there say nothing about generalisation.")
    return Table("fit", cols, rows, align, groups, notes=notes,
                 title="Closed-loop fit check (beyond the paper): successes per (seed, task) on each policy's "
                       "own training start states.")


def training_table(summary: dict) -> Table | None:
    """App. B: final training L1 per condition and seed (dagger: not converged), mean +- sd."""
    training = summary["training"]
    if not training:
        return None
    seeds = sorted({s for t in training.values() for s in t["seeds"]}, key=float)
    rows = []
    thresholds = set()
    for name, t in training.items():
        cells = []
        for s in seeds:
            g = t["seeds"].get(s)
            if g is None:
                cells.append(NONE)
                continue
            cells.append(format_l1(g["final_l1"]) + ("" if g["converged"] else DAGGER))
            if not g["converged"] and g["converged_max_l1"] is not None:
                thresholds.add(g["converged_max_l1"])
        rows.append([name] + cells + [format_mean_sd(t["mean_l1"], t["sd_l1"]), f"{t['n_converged']}/{t['n']}"])
    notes = ["Final training L1 (plain L1 of the last logging interval); mean \u00b1 sample sd over "
             "seeds. An optimisation diagnostic only: it does not predict closed-loop success."]
    if any(not g["converged"] for t in training.values() for g in t["seeds"].values()):
        limit = f" (final L1 above {' / '.join(f'{x:g}' for x in sorted(thresholds))})" if thresholds else ""
        notes.append(f"{DAGGER}Did not converge{limit}; the contrasts are also reported with this seed "
                     "excluded from both conditions.")
    cols = ["condition"] + [f"seed {s}" for s in seeds] + [f"mean {PLUS_MINUS} sd", "converged"]
    return Table("training", cols, rows, "l" + "r" * len(seeds) + "cc", notes=notes,
                 title="App. B. Final training L1 per condition and seed (an optimisation diagnostic only).")


BUILDERS = {
    "conditions": conditions_table,
    "main": main_table,
    "sensitivity": sensitivity_table,
    "cells": cells_table,
    "seeds": seeds_table,
    "layout": layout_table,
    "frame": frame_table,
    "knockout": knockout_table,
    "fit": fit_table,
    "training": training_table,
}


def build_tables(summary: dict) -> dict[str, Table | None]:
    """Every table by name; None where its experiment has no records."""
    return {name: build(summary) for name, build in BUILDERS.items()}
