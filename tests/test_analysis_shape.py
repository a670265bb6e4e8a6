"""Records of another shape (2 seeds, 2 tasks, 7 episodes, non-integer shifts/angles, a partial
knockout) are analysed as they come, checked against an independent plain-Python computation."""

from __future__ import annotations

import json
import math
import random

import pytest
from scipy.stats import binomtest, norm

from geocond.analysis.run import run_analysis

SEEDS = (7, 3)  # deliberately not in order: keys must come out sorted numerically
TASKS = (5, 1)
EPISODES = range(7)
CONDS = ("base", "x", "y")
SHIFTS = (0, 2.5, 10.0)  # 10.0 is int-valued: key "10"
ANGLES = (0, 22.5)


def _rec(exp, cond, seed, task, ep, rng, **extra):
    success = rng.random() < 0.45
    reach = success or rng.random() < 0.5
    grasp = success or (reach and rng.random() < 0.5)
    transport = success or (grasp and rng.random() < 0.5)
    rec = {"experiment": exp, "condition": cond, "seed": seed, "task": task, "episode": ep,
           "success": success, "reach": reach, "grasp": grasp, "transport": transport,
           "place": success, "min_ee_obj_dist": round(rng.uniform(0.01, 0.3), 4), **extra}
    return rec


def build(rng):
    recs = []
    for cond in CONDS:
        for s in SEEDS:
            for t in TASKS:
                for e in EPISODES:
                    recs.append(_rec("main", cond, s, t, e, rng, steps=100))
    recs[5]["error"] = "simulator crashed"
    recs[5]["success"] = recs[5]["place"] = False
    for cond in ("x", "base"):
        for shift in SHIFTS:
            for e in EPISODES:
                recs.append(_rec("layout", cond, 3, 1, e, rng, shift_cm=shift))
        for angle in ANGLES:
            for e in EPISODES:
                recs.append(_rec("frame", cond, 3, 1, e, rng, angle_deg=angle))
    for mode in ("zero", "shuffle"):
        for t in TASKS:  # seed 7 only, plus one key main does not have
            for e in EPISODES:
                recs.append(_rec("knockout", "x", 7, t, e, rng, knockout=mode))
        recs.append(_rec("knockout", "x", 99, 1, 0, rng, knockout=mode))
    return recs


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    rng = random.Random(12345)
    recs = build(rng)
    root = tmp_path_factory.mktemp("shape")
    src = root / "in"
    src.mkdir()
    half = len(recs) // 2
    for name, part in (("a.jsonl", recs[:half]), ("sub/b.jsonl", recs[half:])):
        p = src / name
        p.parent.mkdir(exist_ok=True)
        p.write_text("\n".join(json.dumps(r) for r in part) + "\n\n")  # trailing blank line
    result = run_analysis([src], root / "out", baseline="base", contrasts=[("x", "y")],
                          allow_unknown_names=True)  # made-up names: the analysis is name-agnostic
    summary = json.loads((root / "out" / "summary.json").read_text())
    assert summary == json.loads(json.dumps(result.summary))
    return recs, summary


def wilson(k, n):
    z = norm.ppf(0.975)
    centre = (k + z * z / 2) / (n + z * z)
    half = z * math.sqrt(k * (n - k) / n + z * z / 4) / (n + z * z)
    return [100 * (centre - half), 100 * (centre + half)]


def outcomes(recs, exp, cond, **match):
    return {(r["seed"], r["task"], r["episode"]): r["success"] for r in recs
            if r["experiment"] == exp and r["condition"] == cond
            and all(r.get(k) == v for k, v in match.items())}


def mcnemar(a, b, keys):
    w = sum(a[k] and not b[k] for k in keys)
    l = sum(b[k] and not a[k] for k in keys)
    p = binomtest(min(w, l), w + l, 0.5).pvalue if w + l else 1.0
    return w, l, min(1.0, p)


def test_conditions_rates_wilson_and_errors(data):
    recs, s = data
    assert list(s["main"]["conditions"]) == list(CONDS)
    for cond in CONDS:
        o = outcomes(recs, "main", cond)
        k, n = sum(o.values()), len(o)
        c = s["main"]["conditions"][cond]
        assert (c["successes"], c["n"]) == (k, n) and n == 28
        assert c["rate_pct"] == pytest.approx(100 * k / n)
        assert c["wilson_pct"] == pytest.approx(wilson(k, n), abs=1e-9)
        reach = sum(r["reach"] for r in recs if r["experiment"] == "main" and r["condition"] == cond)
        assert c["stages_pct"]["reach"] == pytest.approx(100 * reach / n)
        assert list(c["cells"]) == ["3/1", "3/5", "7/1", "7/5"]
        for cell, v in c["cells"].items():
            seed, task = map(int, cell.split("/"))
            assert v == sum(x for (sd, t, _), x in o.items() if (sd, t) == (seed, task))
    assert s["main"]["conditions"]["base"]["errors"] == 1
    assert s["main"]["conditions"]["x"]["errors"] == 0


def test_contrasts_against_independent_mcnemar_loso_and_task_exclusion(data):
    recs, s = data
    contrasts = s["main"]["contrasts"]
    assert [(c["a"], c["b"]) for c in contrasts] == [("x", "base"), ("y", "base"), ("x", "y")]
    for c in contrasts:
        a, b = outcomes(recs, "main", c["a"]), outcomes(recs, "main", c["b"])
        keys = sorted(a)
        w, l, p = mcnemar(a, b, keys)
        assert (c["wins"], c["losses"]) == (w, l)
        assert c["p"] == pytest.approx(p, rel=1e-9)
        assert c["diff_pp"] == pytest.approx(100 * (sum(a.values()) - sum(b.values())) / len(keys))
        assert list(c["per_seed_pp"]) == ["3", "7"]
        for seed in (3, 7):
            ks = [k for k in keys if k[0] == seed]
            assert c["per_seed_pp"][str(seed)] == pytest.approx(
                100 * (sum(a[k] for k in ks) - sum(b[k] for k in ks)) / len(ks))
            rest = [k for k in keys if k[0] != seed]
            w2, l2, p2 = mcnemar(a, b, rest)
            lo = c["loso"][str(seed)]
            assert (lo["wins"], lo["losses"]) == (w2, l2)
            assert lo["p"] == pytest.approx(p2, rel=1e-9)
        diffs = [v["diff_pp"] for v in c["loso"].values()]
        assert c["loso_range_pp"] == [min(diffs), max(diffs)]
        assert list(c["without_task_pp"]) == ["1", "5"]
        for task in (1, 5):
            ks = [k for k in keys if k[1] != task]
            assert c["without_task_pp"][str(task)] == pytest.approx(
                100 * (sum(a[k] for k in ks) - sum(b[k] for k in ks)) / len(ks))
        cells = {}
        for k in keys:
            cells.setdefault(k[:2], [0, 0])
            cells[k[:2]][0] += a[k]
            cells[k[:2]][1] += b[k]
        cw = sum(x > y for x, y in cells.values())
        cl = sum(x < y for x, y in cells.values())
        cs = c["cell_signs"]
        assert (cs["wins"], cs["ties"], cs["losses"]) == (cw, 4 - cw - cl, cl)
        assert cs["p"] == pytest.approx(binomtest(cw, cw + cl, 0.5).pvalue if cw + cl else 1.0)


def test_layout_and_frame_keys_are_natural_number_strings(data):
    recs, s = data
    assert list(s["layout"]["x"]) == ["0", "2.5", "10"]
    assert list(s["frame"]["base"]) == ["0", "22.5"]
    for cond in ("x", "base"):
        for shift, key in zip(SHIFTS, ("0", "2.5", "10")):
            group = [r for r in recs if r["experiment"] == "layout" and r["condition"] == cond
                     and r["shift_cm"] == shift]
            g = s["layout"][cond][key]
            assert (g["successes"], g["n"]) == (sum(r["success"] for r in group), len(group))
            assert g["mean_min_dist_m"] == pytest.approx(sum(r["min_ee_obj_dist"] for r in group) / len(group))
            assert g["stages_pct"]["grasp"] == pytest.approx(100 * sum(r["grasp"] for r in group) / len(group))


def test_knockout_pairs_with_main_over_shared_keys_only(data):
    recs, s = data
    assert list(s["knockout"]) == ["x"]
    assert list(s["knockout"]["x"]) == ["zero", "shuffle"]
    main = outcomes(recs, "main", "x")
    for mode in ("zero", "shuffle"):
        ko = outcomes(recs, "knockout", "x", knockout=mode)
        g = s["knockout"]["x"][mode]
        assert (g["successes"], g["n"]) == (sum(ko.values()), 15)
        shared = sorted(set(ko) & set(main))
        assert g["paired_n"] == len(shared) == 14
        w, l, p = mcnemar(ko, main, shared)  # wins: knockout succeeded where main failed
        assert (g["vs_main"]["wins"], g["vs_main"]["losses"]) == (w, l)
        assert g["vs_main"]["p"] == pytest.approx(p, rel=1e-9)
        assert g["vs_main"]["diff_pp"] == pytest.approx(
            100 * (sum(ko[k] for k in shared) - sum(main[k] for k in shared)) / len(shared))
        assert g["wilson_pct"] == pytest.approx(wilson(g["successes"], g["n"]), abs=1e-9)


def test_knockout_table_written(data, tmp_path):
    recs, _ = data
    p = tmp_path / "r.jsonl"
    p.write_text("\n".join(json.dumps(r) for r in recs))
    res = run_analysis([p], tmp_path / "out", baseline="base", allow_unknown_names=True)
    tex = (tmp_path / "out" / "tables" / "knockout.tex").read_text()
    assert "zero" in tex and "shuffle" in tex and r"\bottomrule" in tex
    assert res.skipped_tables == []


def test_frame_layout_only_records_without_main(tmp_path, capsys):
    from geocond.cli import main as cli_main

    rng = random.Random(3)
    recs = [_rec("frame", "abs", 0, 0, e, rng, angle_deg=a) for a in (0, 90) for e in range(4)]
    recs += [_rec("layout", "abs", 0, 0, e, rng, shift_cm=2.5) for e in range(4)]
    p = tmp_path / "r.jsonl"
    p.write_text("\n".join(json.dumps(r) for r in recs))
    out = tmp_path / "out"
    assert cli_main(["analyze", str(p), "--out", str(out), "--contrast", "c1", "f0", "--allow-unknown-names"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["main"] is None and s["knockout"] == {}
    assert s["layout"]["abs"]["2.5"]["n"] == 4
    assert sorted(q.name for q in (out / "tables").iterdir()) == [
        "frame.html", "frame.tex", "layout.html", "layout.tex"]
    assert sorted(q.name for q in (out / "figures").iterdir()) == ["frame.pdf", "frame.png"]
    stdout = capsys.readouterr().out
    for name in ("main", "sensitivity", "cells", "knockout"):
        assert f"skipped tables/{name}.tex" in stdout
