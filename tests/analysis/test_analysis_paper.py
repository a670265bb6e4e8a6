"""`geocond analyze` on paper-like records reproduces every published number, and writes
booktabs tables (+HTML) and non-empty figures."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from fixtures.paper_records import CELLS, TASKS, TRAINABLE_PARAMETERS, TRAINING_L1, paper_records, write_jsonl, write_training_summaries
from geocond.cli import main as cli_main

# Sec. 3's contrasts beyond "vs c0", as the paper lists them.
WORKFLOW_CONTRASTS = [("c1", "f0"), ("c2", "f0"), ("f0", "f0-shuffled"), ("f0", "b1")]


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper_records")
    write_jsonl(root / "records" / "main.jsonl", [r for r in paper_records() if r["experiment"] == "main"])
    write_jsonl(root / "records" / "diag" / "frame_layout.jsonl",
                [r for r in paper_records() if r["experiment"] != "main"])
    return root / "records"


def analyze(records, out, *options):
    assert cli_main(["analyze", str(records), "--out", str(out), *options]) == 0
    return out


@pytest.fixture(scope="module")
def run(records, tmp_path_factory):
    options = ["--baseline", "c0"]
    for a, b in WORKFLOW_CONTRASTS:
        options += ["--contrast", a, b]
    return analyze(records, tmp_path_factory.mktemp("paper") / "out", *options)


@pytest.fixture(scope="module")
def summary(run):
    return json.loads((run / "summary.json").read_text())


@pytest.fixture(scope="module")
def declared_run(records, tmp_path_factory):
    """The supplement's way: records without training summaries, b1 seed 0 declared failed."""
    return analyze(records, tmp_path_factory.mktemp("declared") / "out", "--failed-run", "b1:0")


@pytest.fixture(scope="module")
def trained_run(records, tmp_path_factory):
    """The workflow's way: the runs' training summaries say which run failed; study contrasts by default."""
    root = tmp_path_factory.mktemp("trained")
    summaries = write_training_summaries(root / "train")
    return analyze(records, root / "out", "--training", *map(str, summaries))


def load_summary(out):
    return json.loads((out / "summary.json").read_text())


def contrast(summary, a, b):
    matches = [c for c in summary["main"]["contrasts"] if (c["a"], c["b"]) == (a, b)]
    assert matches, f"no contrast {a} vs {b}"
    return matches[0]


def printed(value: float, text: str) -> bool:
    """value shown at the precision of the paper's printed ``text``."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return f"{value:.{decimals}f}" == text


def r1(x: float) -> float:
    return round(x, 1) + 0.0  # + 0.0 turns -0.0 into 0.0


# ------------------------------------------------------------------------- Table 2
TABLE2 = [
    # condition, k, rate, wilson lo, hi, wins, losses, p as printed
    ("f0-shuffled", 33, 36.7, 27.4, 47.0, 18, 7, "0.043"),
    ("c2", 31, 34.4, 25.4, 44.7, 16, 7, "0.093"),
    ("f0", 26, 28.9, 20.5, 39.0, 14, 10, "0.541"),
    ("c1", 25, 27.8, 19.6, 37.8, 12, 9, "0.664"),
    ("c0", 22, 24.4, 16.7, 34.2, None, None, None),
    ("b1", 10, 11.1, 6.1, 19.3, 3, 15, "0.0075"),
]


@pytest.mark.parametrize("row", TABLE2, ids=[r[0] for r in TABLE2])
def test_table2_success_rate_wilson_and_mcnemar_vs_baseline(summary, row):
    cond, k, rate, lo, hi, wins, losses, p = row
    c = summary["main"]["conditions"][cond]
    assert (c["successes"], c["n"]) == (k, 90)
    assert r1(c["rate_pct"]) == rate
    assert [r1(x) for x in c["wilson_pct"]] == [lo, hi]
    if wins is None:
        assert c["vs_baseline"] is None
    else:
        assert (c["vs_baseline"]["wins"], c["vs_baseline"]["losses"]) == (wins, losses)
        assert printed(c["vs_baseline"]["p"], p)


def test_table2_ordering_by_rate_in_main_tex(run):
    tex = (run / "tables" / "main.tex").read_text()
    order = [tex.index(f"\n{cond} ") for cond, *_ in TABLE2]
    assert order == sorted(order)
    assert "18--7, 0.043" in tex and "3--15, 0.0075" in tex and "36.7 [27.4, 47.0]" in tex


# ------------------------------------------------------------------------- Table 1
TABLE1 = [
    # condition, pathway, content, role, what it feeds, trainable (the paper's counts, via the summaries)
    ("c0", "---", "no object/goal geometry", "baseline", "---", "6,215,224"),
    ("c1", "tokens", "same g\\_t via 6->2 MLP", "matched-input control",
     "g (6-d) via Linear 6$\\to$2 + GELU into the input projection", "6,217,286"),
    ("c2", "tokens", "relative geometry (14-d concat)", "pathway A", "rel14 (14-d) into the input projection",
     "6,229,560"),
    ("f0", "decay gate", "invariant increments g\\_t", "pathway B", "g (6-d) into every GDN decay gate (Eq. 1)",
     "6,217,258"),
    ("f0-shuffled", "decay gate", "shuffled training g\\_t", "alignment control",
     "g (6-d) into every GDN decay gate (Eq. 1); permuted in time in training", "6,217,258"),
    ("b1", "decay gate", "token clock", "content control", "clock (6-d) into every GDN decay gate (Eq. 1)",
     "6,217,258"),
]


def test_table1_condition_matrix_route_feeds_and_trainable_count_from_the_training_summaries(trained_run):
    from geocond.conditions import CONDITIONS

    conditions = load_summary(trained_run)["conditions"]
    assert list(conditions) == list(CONDITIONS)  # registry order; no state policy, none unregistered
    for name, c in conditions.items():
        reg = CONDITIONS[name]
        assert (c["pathway"], c["content"], c["role"]) == (reg.pathway, reg.content, reg.role)
        assert (c["token_features"], c["gate_features"]) == (reg.token_features, reg.gate_features)
        assert c["trainable_parameters"] == TRAINABLE_PARAMETERS[name]
        assert c["trainable_parameters_by_seed"] == {s: TRAINABLE_PARAMETERS[name] for s in ("0", "1", "2")}
    assert conditions["c1"]["token_embed_dim"] == 2 and conditions["f0-shuffled"]["shuffle_gate_features_in_training"]
    tex = (trained_run / "tables" / "conditions.tex").read_text()
    check_booktabs(tex)
    assert "condition & pathway & content & role & feeds & trainable \\\\" in tex
    for row in TABLE1:
        assert " & ".join(row) + " \\\\" in tex, row
    assert "6,215,224--6,229,560, within 0.23\\% of each other" in tex  # Sec. 2: "within 0.25%"
    page = (trained_run / "tables" / "conditions.html").read_text()
    assert "<table" in page and "6,229,560" in page and "Linear 6\u21922 + GELU" in page


def test_table1_without_training_summaries_has_no_count_and_says_why(run):
    conditions = load_summary(run)["conditions"]
    assert all(c["trainable_parameters"] is None and c["trainable_parameters_by_seed"] == {}
               for c in conditions.values())
    tex = (run / "tables" / "conditions.tex").read_text()
    check_booktabs(tex)
    assert "b1 & decay gate & token clock & content control & clock (6-d) into every GDN decay gate (Eq. 1) & n/a" \
        in tex
    note = tex[tex.index(r"\end{tabular}"):]
    assert "no training summaries were given (geocond analyze --training)" in note
    assert "6,2" not in tex  # no count that is not this study's


# ------------------------------------------------------------------------- Sec. 3 paired tests
SEC3 = [
    # a, b, wins, losses, p printed, diff pp printed
    ("f0", "f0-shuffled", 12, 19, "0.28", -7.8),
    ("c1", "f0", 13, 14, "1.0", -1.1),
    ("c2", "c0", 16, 7, "0.093", 10.0),
    ("c2", "f0", 15, 10, "0.42", 5.6),
    ("f0-shuffled", "c0", 18, 7, "0.043", 12.2),
    ("f0", "b1", 20, 4, "0.0015", 17.8),
    ("b1", "c0", 3, 15, "0.0075", -13.3),
]


@pytest.mark.parametrize("row", SEC3, ids=[f"{r[0]}-{r[1]}" for r in SEC3])
def test_sec3_paired_contrasts(summary, row):
    a, b, wins, losses, p, diff = row
    c = contrast(summary, a, b)
    assert (c["wins"], c["losses"]) == (wins, losses)
    assert printed(c["p"], p)
    assert r1(c["diff_pp"]) == diff


def test_contrast_order_baseline_first_then_extra_in_given_order(summary):
    pairs = [(c["a"], c["b"]) for c in summary["main"]["contrasts"]]
    conds = list(summary["main"]["conditions"])
    assert pairs[: len(conds) - 1] == [(c, "c0") for c in conds if c != "c0"]
    assert pairs[len(conds) - 1:] == WORKFLOW_CONTRASTS


def test_sec3_shuffled_vs_c0_cell_signs(summary):
    cs = contrast(summary, "f0-shuffled", "c0")["cell_signs"]
    assert (cs["wins"], cs["ties"], cs["losses"]) == (6, 1, 2)
    assert printed(cs["p"], "0.289")


def test_sec3_seed0_excluded_equals_loso_seed0(summary):
    b1_c0 = contrast(summary, "b1", "c0")["loso"]["0"]
    assert (b1_c0["wins"], b1_c0["losses"]) == (3, 8) and printed(b1_c0["p"], "0.227")
    assert printed(b1_c0["p"], "0.23")  # Table 2 footnote
    f0_b1 = contrast(summary, "f0", "b1")["loso"]["0"]
    assert (f0_b1["wins"], f0_b1["losses"]) == (9, 4) and printed(f0_b1["p"], "0.267")
    # b1 10/60 (16.7%) vs c0 15/60 (25.0%) without seed 0
    cells = summary["main"]["conditions"]
    for cond, k in (("b1", 10), ("c0", 15)):
        assert sum(v for key, v in cells[cond]["cells"].items() if not key.startswith("0/")) == k
    assert r1(b1_c0["diff_pp"]) == r1((10 - 15) / 60 * 100)


# ------------------------------------------------------------------------- Sec. 3.2 failed seed
def test_sec32_declared_failed_run_reports_b1_vs_c0_pooled_and_without_seed0(declared_run):
    s = load_summary(declared_run)
    assert s["failed_runs"] == [{"condition": "b1", "seed": 0, "sources": ["declared"]}]
    b1_c0 = contrast(s, "b1", "c0")
    assert (b1_c0["wins"], b1_c0["losses"]) == (3, 15) and printed(b1_c0["p"], "0.0075")  # pooled
    ex = b1_c0["excluding_failed"]
    assert ex["seeds"] == [0] and ex["paired_n"] == 60
    assert (ex["wins"], ex["losses"]) == (3, 8)
    assert printed(ex["p"], "0.23") and printed(ex["p"], "0.227")  # Table 2 footnote, Sec. 3.2
    assert r1(ex["diff_pp"]) == r1((10 - 15) / 60 * 100)  # 10/60 vs 15/60
    f0_b1 = contrast(s, "f0", "b1")["excluding_failed"]
    assert (f0_b1["wins"], f0_b1["losses"]) == (9, 4) and printed(f0_b1["p"], "0.267")
    for a, b in (("c1", "c0"), ("f0-shuffled", "c0"), ("c1", "f0"), ("f0", "f0-shuffled")):
        assert contrast(s, a, b)["excluding_failed"] is None  # b1 not involved


def test_sec32_table2_footnote_marks_b1_and_gives_the_excluded_contrast(declared_run):
    tex = (declared_run / "tables" / "main.tex").read_text()
    assert "b1 & 10/90 & 11.1 [6.1, 19.3] & 3--15, 0.0075$^\\dagger$ \\\\" in tex
    assert tex.count("$^\\dagger$") == 2  # the b1 row and its footnote
    note = tex[tex.index(r"\end{tabular}"):]
    assert "b1 seed 0" in note and "b1 vs. c0 is 3--8, p = 0.227" in note
    page = (declared_run / "tables" / "main.html").read_text()
    assert "3\u201315, 0.0075\u2020" in page and "b1 vs. c0 is 3\u20138, p = 0.227" in page


def test_sec32_seed_excluded_counts_of_each_condition_beside_wins_losses_and_p(declared_run):
    s = load_summary(declared_run)
    b1_c0 = contrast(s, "b1", "c0")["excluding_failed"]
    # "b1 scores 10/60 (16.7%) and c0 15/60 (25.0%): b1-c0 is 3-8, p=0.227"
    assert {k: (v["successes"], v["n"]) for k, v in b1_c0["conditions"].items()} == {"b1": (10, 60), "c0": (15, 60)}
    assert [r1(v["rate_pct"]) for v in b1_c0["conditions"].values()] == [16.7, 25.0]
    f0_b1 = contrast(s, "f0", "b1")["excluding_failed"]
    f0_seeds12 = sum(CELLS["f0"][3:])
    assert {k: (v["successes"], v["n"]) for k, v in f0_b1["conditions"].items()} == {"f0": (f0_seeds12, 60),
                                                                                     "b1": (10, 60)}
    note = (declared_run / "tables" / "main.tex").read_text().split(r"\end{tabular}")[1]
    assert ("Excluding seed 0 from both conditions, b1 scores 10/60 (16.7\\%) and c0 15/60 (25.0\\%): "
            "b1 vs. c0 is 3--8, p = 0.227; f0 scores 15/60 (25.0\\%) and b1 10/60 (16.7\\%): "
            "f0 vs. b1 is 9--4, p = 0.267.") in note
    page = (declared_run / "tables" / "main.html").read_text()
    assert "b1 scores 10/60 (16.7%) and c0 15/60 (25.0%): b1 vs. c0 is 3\u20138, p = 0.227" in page


def test_sec32_failed_seed_is_found_in_the_training_summaries(trained_run, declared_run):
    trained, declared = load_summary(trained_run), load_summary(declared_run)
    assert trained["failed_runs"] == [{"condition": "b1", "seed": 0, "sources": ["training summary"]}]
    assert trained["main"]["contrasts"] == declared["main"]["contrasts"]
    assert (trained_run / "tables" / "main.tex").read_text() == (declared_run / "tables" / "main.tex").read_text()


def test_analyze_without_contrast_runs_the_study_contrasts(trained_run):
    from geocond.conditions import STUDY_CONTRASTS

    main = load_summary(trained_run)["main"]
    pairs = [(c["a"], c["b"]) for c in main["contrasts"]]
    assert pairs[len(main["conditions"]) - 1:] == WORKFLOW_CONTRASTS == list(STUDY_CONTRASTS)
    assert main["skipped_contrasts"] == []


# ------------------------------------------------------------------------- Appendix B
APPENDIX_B = {  # condition: mean +- sd as printed (b1: its seeds)
    "f0-shuffled": "0.214 \u00b1 0.019",
    "f0": "0.217 \u00b1 0.001",
    "c1": "0.256 \u00b1 0.010",
    "c0": "0.282 \u00b1 0.087",
    "c2": "0.295 \u00b1 0.065",
}


def test_appendix_b_training_fit_per_condition_and_seed(trained_run):
    from geocond.analysis.latex import format_mean_sd

    training = load_summary(trained_run)["training"]
    assert list(training) == ["c0", "c1", "c2", "f0", "f0-shuffled", "b1"]  # registry order
    for cond, printed_mean_sd in APPENDIX_B.items():
        t = training[cond]
        assert format_mean_sd(t["mean_l1"], t["sd_l1"]) == printed_mean_sd
        assert (t["n"], t["n_converged"]) == (3, 3)
    b1 = training["b1"]
    assert [b1["seeds"][s]["final_l1"] for s in ("0", "1", "2")] == list(TRAINING_L1["b1"])
    assert [b1["seeds"][s]["converged"] for s in ("0", "1", "2")] == [False, True, True]
    assert b1["seeds"]["0"]["converged_max_l1"] == 0.5 and b1["n_converged"] == 2


def test_appendix_b_training_tex_and_html(trained_run):
    tex = (trained_run / "tables" / "training.tex").read_text()
    check_booktabs(tex)
    assert "condition & seed 0 & seed 1 & seed 2 & mean $\\pm$ sd & converged" in tex
    assert "f0 & 0.216 & 0.217 & 0.218 & 0.217 $\\pm$ 0.001 & 3/3 \\\\" in tex
    assert "b1 & 0.882$^\\dagger$ & 0.262 & 0.258 & 0.467 $\\pm$ 0.359 & 2/3 \\\\" in tex
    assert "Did not converge (final L1 above 0.5)" in tex
    page = (trained_run / "tables" / "training.html").read_text()
    assert "<table" in page and "0.882\u2020" in page and "0.214 \u00b1 0.019" in page


def test_summary_without_training_summaries_has_no_fit_table(run, summary):
    assert summary["training"] == {} and summary["failed_runs"] == []
    assert all(c["excluding_failed"] is None for c in summary["main"]["contrasts"])
    assert not (run / "tables" / "training.tex").exists()


# ------------------------------------------------------------------------- Table 3
TABLE3 = [
    # a, b, seed 0, seed 1, seed 2, LOSO range, without task 8
    ("c1", "f0", -10.0, -6.7, 13.3, [-8.3, 3.3], -6.7),
    ("c2", "c0", 20.0, 16.7, -6.7, [5.0, 18.3], 11.7),
    ("f0", "f0-shuffled", -6.7, 6.7, -23.3, [-15.0, 0.0], -1.7),
    ("f0", "b1", 36.7, 16.7, 0.0, [8.3, 26.7], 26.7),
    ("b1", "c0", -23.3, -6.7, -10.0, [-16.7, -8.3], -20.0),
]


@pytest.mark.parametrize("row", TABLE3, ids=[f"{r[0]}-{r[1]}" for r in TABLE3])
def test_table3_per_seed_loso_and_without_task8(summary, row):
    a, b, s0, s1, s2, loso, wo8 = row
    c = contrast(summary, a, b)
    assert {k: r1(v) for k, v in c["per_seed_pp"].items()} == {"0": s0, "1": s1, "2": s2}
    assert [r1(x) for x in c["loso_range_pp"]] == loso
    assert sorted(c["loso"]) == ["0", "1", "2"]
    assert [r1(min(v["diff_pp"] for v in c["loso"].values())),
            r1(max(v["diff_pp"] for v in c["loso"].values()))] == loso
    assert r1(c["without_task_pp"]["8"]) == wo8
    assert sorted(c["without_task_pp"], key=int) == [str(t) for t in TASKS]


def test_table3_sensitivity_tex_rows(run):
    tex = (run / "tables" / "sensitivity.tex").read_text()
    assert r"c1 $-$ f0 & $-$10.0 & $-$6.7 & 13.3 & [$-$8.3, 3.3] &" in tex
    assert r"without task 8" in tex


# ------------------------------------------------------------------------- Appendix C
def test_appendix_c_cells_and_totals(summary):
    for cond, cells in CELLS.items():
        got = summary["main"]["conditions"][cond]["cells"]
        expected = {f"{s}/{t}": v for (s, t), v in zip([(s, t) for s in (0, 1, 2) for t in TASKS], cells)}
        assert got == expected
        assert summary["main"]["conditions"][cond]["successes"] == sum(cells)
    c2 = summary["main"]["conditions"]["c2"]["cells"]
    assert [sum(v for k, v in c2.items() if k.startswith(f"{s}/")) for s in (0, 1, 2)] == [13, 12, 6]


def test_appendix_c_per_seed_totals(summary):
    for cond, cells in CELLS.items():
        per_seed = summary["main"]["conditions"][cond]["per_seed"]
        assert per_seed == {str(s): {"successes": sum(cells[3 * i:3 * i + 3]), "n": 30}
                            for i, s in enumerate((0, 1, 2))}
    c2 = summary["main"]["conditions"]["c2"]["per_seed"]
    assert [c2[s]["successes"] for s in ("0", "1", "2")] == [13, 12, 6]  # App. C: "c2: 13/12/6"


def test_appendix_c_cells_tex(run):
    tex = (run / "tables" / "cells.tex").read_text()
    check_booktabs(tex)
    assert "f0-shuffled & 7 & 2 & 4 & 6 & 2 & 0 & 9 & 1 & 2 & 13 & 8 & 12 & 33 \\\\" in tex
    assert "c2 & 6 & 5 & 2 & 4 & 8 & 0 & 6 & 0 & 0 & 13 & 12 & 6 & 31 \\\\" in tex
    assert r"\multicolumn{3}{c|}{seed 0}" in tex and r"\multicolumn{4}{c}{total}" in tex
    assert "seed 0 & seed 1 & seed 2 & all \\\\" in tex


# ------------------------------------------------------------------------- Fig. 3 and stages
def test_fig3_reach_rates_and_monotone_stages(summary):
    conds = summary["main"]["conditions"]
    assert r1(conds["c0"]["stages_pct"]["reach"]) == 55.6
    assert r1(conds["b1"]["stages_pct"]["reach"]) == 27.8
    for c in conds.values():
        st = c["stages_pct"]
        assert st["reach"] >= st["grasp"] >= st["transport"] >= st["place"] >= c["rate_pct"]


# ------------------------------------------------------------------------- frame (Sec. 3.3)
def test_frame_relabeling_numbers(summary):
    frame = summary["frame"]
    assert list(frame["state-abs"]) == ["0", "45", "90"]
    assert [g["successes"] for g in frame["state-abs"].values()] == [4, 0, 0]
    assert [round(g["mean_min_dist_m"], 3) for g in frame["state-abs"].values()] == [0.047, 0.107, 0.371]
    for g in frame["state-rel"].values():
        assert (g["successes"], g["n"]) == (7, 10)
        assert [g["stages_pct"][s] for s in ("reach", "grasp", "transport")] == [100.0] * 3
    assert [g["successes"] for g in frame["state-abs-mlp"].values()] == [2, 0, 0]


# ------------------------------------------------------------------------- Table 4
TABLE4 = {
    "c0": ([7, 1, 0], [70, 30, 10], [0.048, 0.061, 0.096]),
    "c2": ([12, 1, 0], [80, 50, 5], [0.054, 0.069, 0.102]),
    "f0": ([12, 1, 0], [70, 15, 10], [0.056, 0.075, 0.099]),
    "f0-shuffled": ([15, 3, 0], [85, 55, 5], [0.050, 0.062, 0.094]),
}


@pytest.mark.parametrize("cond", list(TABLE4))
def test_table4_layout_shift(summary, cond):
    succ, reach, dist = TABLE4[cond]
    by = summary["layout"][cond]
    assert list(by) == ["0", "5", "10"]
    assert [g["successes"] for g in by.values()] == succ
    assert [g["n"] for g in by.values()] == [20, 20, 20]
    assert [round(g["stages_pct"]["reach"]) for g in by.values()] == reach
    assert [round(g["mean_min_dist_m"], 3) for g in by.values()] == dist


def test_table4_layout_tex_row(run):
    tex = (run / "tables" / "layout.tex").read_text()
    assert "f0-shuffled & 15 & 3 & 0 & 85 & 55 & 5 & 0.050 & 0.062 & 0.094" in tex
    assert "success /20" in tex


# ------------------------------------------------------------------------- output files
def _spans(row: str) -> int:
    total = 0
    for cell in row.split("&"):
        m = re.search(r"\\multicolumn\{(\d+)\}", cell)
        total += int(m.group(1)) if m else 1
    return total


def check_booktabs(tex: str) -> None:
    for rule in (r"\toprule", r"\midrule", r"\bottomrule"):
        assert rule in tex
    m = re.search(r"\\begin\{tabular\}\{([^}]*)\}", tex)
    assert m and r"\end{tabular}" in tex
    ncols = sum(ch.isalpha() for ch in m.group(1))
    body = tex[m.end(): tex.index(r"\end{tabular}")]
    rows = [line for line in body.splitlines() if line.rstrip().endswith(r"\\")]
    assert rows
    for row in rows:
        assert _spans(row.rstrip()[:-2]) == ncols, row
    assert tex.count("{") == tex.count("}")


def test_tables_are_booktabs_with_balanced_columns_and_html(run):
    names = {p.stem for p in (run / "tables").glob("*.tex")}
    assert names == {"conditions", "main", "sensitivity", "seeds", "cells", "layout", "frame"}  # no knockout records
    for name in names:
        check_booktabs((run / "tables" / f"{name}.tex").read_text())
        page = (run / "tables" / f"{name}.html").read_text()
        assert "<table" in page and "</table>" in page


PAPER_NUMBERS = {"conditions": "Table 1.", "main": "Table 2.", "sensitivity": "Table 3.", "layout": "Table 4.",
                 "cells": "App. C.", "training": "App. B.", "frame": "Sec. 3.3."}


def test_tables_carry_the_papers_numbers_in_their_captions_and_the_report(trained_run):
    for name, number in PAPER_NUMBERS.items():
        tex = (trained_run / "tables" / f"{name}.tex").read_text()
        assert tex.splitlines()[1].startswith(f"% {number} "), (name, tex.splitlines()[1])
        page = (trained_run / "tables" / f"{name}.html").read_text()
        assert f'<p class="geocond-caption">{number} ' in page, name
    caption = (Path(__file__).resolve().parents[2] / "workflow" / "report" / "tables.rst").read_text()
    for name, number in PAPER_NUMBERS.items():
        assert f"``{name}`` ({number.rstrip('.')}" in caption, name


def test_figures_exist_and_are_nonempty(run):
    for name in ("stages", "frame"):
        pdf = (run / "figures" / f"{name}.pdf").read_bytes()
        png = (run / "figures" / f"{name}.png").read_bytes()
        assert pdf.startswith(b"%PDF") and len(pdf) > 1000
        assert png.startswith(b"\x89PNG") and len(png) > 1000


def test_summary_json_is_strict_json(run):
    text = (run / "summary.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    data = json.loads(text)
    assert set(data) == {"records", "conditions", "main", "fit", "frame", "layout", "knockout", "training",
                         "failed_runs"}
    assert data["records"]["no_observation"] == 0 and data["records"]["invalid_placements"] == 0
    assert data["knockout"] == {} and data["fit"] == {}


def _markdown_rows(table: str, first_cell: str) -> dict[str, list[str]]:
    rows = ([c.strip() for c in line.strip("|").split("|")] for line in table.splitlines() if line.startswith("| "))
    return {row[0]: row for row in rows if row[0].startswith(first_cell)}


def test_compare_paper_shows_the_papers_numbers_in_both_columns_for_the_papers_records(run):
    import subprocess

    script = Path(__file__).resolve().parents[2] / "bench" / "compare_paper.py"
    proc = subprocess.run([sys.executable, str(script), str(run / "summary.json")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    tables = proc.stdout.split("### ")
    main_rows = [[c.strip() for c in line.strip("|").split("|")] for line in tables[1].splitlines()
                 if line.startswith("| ") and "/90" in line]
    assert len(main_rows) == 6
    for name, success, _rate, vs_c0, paper_success, paper_vs_c0 in main_rows:
        assert success == paper_success, name
        assert vs_c0.replace(" ", "") == paper_vs_c0.replace(" ", ""), name  # wins-losses and p
    assert {row[0]: row[5] for row in main_rows}["b1"] == "3-15, 0.0075"  # the paper's digits, not 0.008
    # Table 3: the paper's p as printed (0.28, 1.0), its per-seed differences and its LOSO ranges, which
    # the paper's records reproduce in the run's columns
    sensitivity = _markdown_rows(tables[2], "c")
    sensitivity.update(_markdown_rows(tables[2], "f0"))
    sensitivity.update(_markdown_rows(tables[2], "b1"))
    assert sensitivity["f0 - f0-shuffled"][7] == "12-19, 0.28" and sensitivity["c1 - f0"][7] == "13-14, 1.0"
    assert sensitivity["b1 - c0"][9] == "[-16.7, -8.3]" and sensitivity["c1 - f0"][9] == "[-8.3, +3.3]"
    for contrast in ("c1 - f0", "c2 - c0", "f0 - f0-shuffled", "f0 - b1", "b1 - c0"):
        row = sensitivity[contrast]
        assert row[1].split(",")[0] == row[7].split(",")[0], contrast  # wins-losses
        assert row[4] == row[8] and row[5] == row[9] and row[6] == row[10], contrast  # seeds, LOSO, without task 8
    layout = _markdown_rows(tables[3], "f0-shuffled")["f0-shuffled"]
    assert layout[7] == "0.050 / 0.062 / 0.094" and layout[3] == layout[7]  # 0.050, not 0.05
    frame = _markdown_rows(tables[4], "state")
    assert frame["state-abs"][1] == "4/10 / 0/10 / 0/10" and frame["state-abs"][4] == "4 / 0 / 0"
    assert frame["state-rel"][1] == "7/10 / 7/10 / 7/10" and frame["state-rel"][6] == "100 / 100 / 100"
    assert "Kendall's tau between the two success counts: 1.00" in proc.stdout


def test_compare_paper_writes_equal_success_counts_as_a_tie():
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "bench" / "compare_paper.py"
    spec = importlib.util.spec_from_file_location("compare_paper", path)
    compare_paper = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(compare_paper)
    counts = {"c0": 75, "c1": 68, "c2": 76, "f0": 74, "f0-shuffled": 68, "b1": 72}
    summary = {"main": {"conditions": {n: {"successes": k} for n, k in counts.items()}}}
    run_order = compare_paper.ordering(summary)[0]
    assert run_order == "- run: c2 (76) > c0 (75) > f0 (74) > b1 (72) > f0-shuffled (68) = c1 (68)"
