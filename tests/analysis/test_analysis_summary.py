"""Records of another shape (2 seeds, 2 tasks, 7 episodes, non-integer shifts/angles, a partial
knockout) are analysed as they come, checked against an independent plain-Python computation."""

from __future__ import annotations

import json
import math
import random

import pytest
from scipy.stats import binomtest, norm

from geocond.analysis.run import format_report, run_analysis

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
    for cond in ("x", "base"):  # the fit check: two own training states per (seed, task)
        for s in SEEDS:
            for t in TASKS:
                for e in (20, 21):
                    recs.append(_rec("fit", cond, s, t, e, rng, steps=100))
    for r in recs:  # x seed 3 fits none of task 5's own states; every other fit cell one or more
        if r["experiment"] == "fit":
            fails = (r["condition"], r["seed"], r["task"]) == ("x", 3, 5)
            r.update(success=not fails and r["episode"] == 20 or (not fails and r["success"]))
            r["place"] = r["success"]
            r["reach"] = r["reach"] or r["success"]
            r["grasp"] = r["grasp"] or r["success"]
            r["transport"] = r["transport"] or r["success"]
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
    assert res.skipped_tables == ["conditions", "training"]  # no registered condition, no training summaries


def test_fit_check_counts_own_state_successes_and_flags_the_policy_that_fits_no_state_of_a_task(data, tmp_path):
    recs, s = data
    fit = s["fit"]
    assert list(fit["conditions"]) == ["x", "base"]
    for cond in ("x", "base"):
        own = outcomes(recs, "fit", cond)
        c = fit["conditions"][cond]
        assert len(own) == 8 and (c["successes"], c["n"]) == (sum(own.values()), 8)
        for seed in SEEDS:
            for task in TASKS:
                cell = [v for (sd, t, _), v in own.items() if (sd, t) == (seed, task)]
                assert c["cells"][f"{seed}/{task}"] == {"successes": sum(cell), "n": 2}
        held = outcomes(recs, "main", cond)
        assert c["heldout_rate_pct"] == pytest.approx(100 * sum(held.values()) / len(held))
    assert fit["not_fitting"] == [{"condition": "x", "seed": 3, "tasks": [5]}]
    p = tmp_path / "r.jsonl"
    p.write_text("\n".join(json.dumps(r) for r in recs))
    res = run_analysis([p], tmp_path / "out", baseline="base", allow_unknown_names=True)
    text = format_report(res)
    assert "warning: policy x seed 3 failed its own training states of task 5 (0/2)" in text
    tex = (tmp_path / "out" / "tables" / "fit.tex").read_text()
    assert tex.count(r"0/2$^\dagger$") == 1  # the one cell x fits none of
    assert "did not fit" in tex
    # true for official and scripted data alike: where the fit rollouts start
    assert "rolled out from the first simulator state of its own training demonstrations" in tex
    page = (tmp_path / "out" / "tables" / "fit.html").read_text()
    assert "rolled out from the first simulator state of its own training demonstrations" in page


def write_training(folder, runs):
    """runs: (policy, seed, final_l1, converged) -> folder/<policy>/seed<S>/summary.json files."""
    paths = []
    for name, seed, l1, converged in runs:
        path = folder / name / f"seed{seed}" / "summary.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        # json.dumps writes NaN as the trainer's json.dumps does for a diverged run
        path.write_text(json.dumps({"condition": name, "policy": name, "seed": seed, "final_l1": l1,
                                    "converged": converged, "converged_max_l1": 0.4}))
        paths.append(path)
    return paths


def test_failed_seeds_are_left_out_of_both_conditions_of_each_affected_contrast(data, tmp_path):
    recs, _ = data
    p = tmp_path / "r.jsonl"
    p.write_text("\n".join(json.dumps(r) for r in recs))
    train = write_training(tmp_path / "train", [("x", 7, 0.9, False), ("x", 3, 0.2, True),
                                                 ("base", 7, 0.3, True), ("base", 3, 0.35, True)])
    res = run_analysis([p], tmp_path / "out", baseline="base", contrasts=[("x", "y"), ("y", "base")],
                       training=train, failed_runs=[("y", 3)], allow_unknown_names=True)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s == json.loads(json.dumps(res.summary))
    assert s["failed_runs"] == [{"condition": "x", "seed": 7, "sources": ["training summary"]},
                                {"condition": "y", "seed": 3, "sources": ["declared"]}]
    by_pair = {(c["a"], c["b"]): c for c in s["main"]["contrasts"]}
    expected_excluded = {("x", "base"): [7], ("y", "base"): [3], ("x", "y"): [3, 7]}
    for pair, seeds in expected_excluded.items():
        ex = by_pair[pair]["excluding_failed"]
        assert ex["seeds"] == seeds
        a, b = outcomes(recs, "main", pair[0]), outcomes(recs, "main", pair[1])
        rest = sorted(k for k in a if k[0] not in seeds)
        assert ex["paired_n"] == len(rest)
        if rest:
            w, l, pv = mcnemar(a, b, rest)
            assert (ex["wins"], ex["losses"]) == (w, l) and ex["p"] == pytest.approx(pv, rel=1e-9)
            assert ex["diff_pp"] == pytest.approx(100 * (sum(a[k] for k in rest) - sum(b[k] for k in rest)) / len(rest))
        else:  # both seeds excluded: nothing left to test
            assert (ex["wins"], ex["losses"], ex["p"], ex["diff_pp"]) == (None, None, None, None)
    assert by_pair[("x", "base")]["excluding_failed"]["wins"] == by_pair[("x", "base")]["loso"]["7"]["wins"]
    note = (tmp_path / "out" / "tables" / "main.tex").read_text().split(r"\end{tabular}")[1].lower()
    assert "x seed 7, y seed 3" in note
    # each condition's count over the keys left, beside wins, losses and p, per excluded-seed contrast
    for pair, seeds in expected_excluded.items():
        ex = by_pair[pair]["excluding_failed"]
        a, b = outcomes(recs, "main", pair[0]), outcomes(recs, "main", pair[1])
        rest = [k for k in a if k[0] not in seeds]
        assert list(ex["conditions"]) == list(pair)
        for name, o in zip(pair, (a, b)):
            k = sum(o[key] for key in rest)
            assert ex["conditions"][name] == {"successes": k, "n": len(rest),
                                              "rate_pct": pytest.approx(100 * k / len(rest)) if rest else None}
    xb, yb = by_pair[("x", "base")]["excluding_failed"], by_pair[("y", "base")]["excluding_failed"]
    page = (tmp_path / "out" / "tables" / "main.html").read_text().lower()
    assert (f"excluding seed 7 from both conditions, x scores {xb['conditions']['x']['successes']}/14 "
            f"({100 * xb['conditions']['x']['successes'] / 14:.1f}%) and base "
            f"{xb['conditions']['base']['successes']}/14") in page
    assert f"x vs. base is {xb['wins']}--{xb['losses']}, p = " in note
    assert f"excluding seed 3 from both conditions, y scores {yb['conditions']['y']['successes']}/14" in note
    assert "x vs. y has no keys left" in note  # the extra contrast, both seeds excluded
    text = format_report(res)
    assert "x - y: " in text and "(excluding seeds 3, 7: no keys left)" in text
    assert f"(excluding seed 7: x {xb['conditions']['x']['successes']}/14 (" in text


def test_training_fit_mean_sd_and_a_diverged_run(data, tmp_path):
    import statistics

    recs, _ = data
    p = tmp_path / "r.jsonl"
    p.write_text("\n".join(json.dumps(r) for r in recs if r["experiment"] != "main"))
    l1 = {"x": (0.31, 0.12, 0.205), "y": (float("nan"), 0.2)}
    write_training(tmp_path / "train", [("x", s, v, v <= 0.4) for s, v in zip((10, 2, 1), l1["x"])]
                   + [("y", s, v, False) for s, v in zip((0, 1), l1["y"])])
    res = run_analysis([p], tmp_path / "out", training=[tmp_path / "train"], allow_unknown_names=True)  # a folder of summaries
    text = (tmp_path / "out" / "summary.json").read_text()
    assert "NaN" not in text
    t = json.loads(text)["training"]
    assert list(t["x"]["seeds"]) == ["1", "2", "10"]  # numerically
    assert t["x"]["mean_l1"] == pytest.approx(statistics.fmean(l1["x"]))
    assert t["x"]["sd_l1"] == pytest.approx(statistics.stdev(l1["x"]))
    assert (t["x"]["n"], t["x"]["n_converged"]) == (3, 3)
    assert t["y"]["seeds"]["0"] == {"final_l1": None, "converged": False, "converged_max_l1": 0.4}
    assert t["y"]["mean_l1"] is None and t["y"]["sd_l1"] is None
    assert res.summary["main"] is None and "training" in res.tables
    tex = (tmp_path / "out" / "tables" / "training.tex").read_text()
    assert "y & n/a$^\\dagger$ & 0.200$^\\dagger$ & --- & --- & n/a & 0/2 \\\\" in tex


def test_study_contrasts_by_default_where_their_conditions_have_records(tmp_path, capsys):
    from geocond.cli import main as cli_main

    rng = random.Random(5)
    recs = [_rec("main", c, 0, 0, e, rng) for c in ("c0", "c1", "f0", "b1") for e in range(6)]
    p = tmp_path / "r.jsonl"
    p.write_text("\n".join(json.dumps(r) for r in recs))

    def pairs(*options):
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        assert cli_main(["analyze", str(p), "--out", str(out), *options]) == 0
        main = json.loads((out / "summary.json").read_text())["main"]
        return [(c["a"], c["b"]) for c in main["contrasts"][3:]], main["skipped_contrasts"]

    extra, skipped = pairs()
    assert extra == [("c1", "f0"), ("f0", "b1")]
    assert skipped == [{"a": "c2", "b": "f0", "reason": "no main-experiment records of c2"},
                       {"a": "f0", "b": "f0-shuffled", "reason": "no main-experiment records of f0-shuffled"}]
    assert "skipped contrast c2 - f0: no main-experiment records of c2" in capsys.readouterr().out
    assert pairs("--no-contrasts") == ([], [])
    assert pairs("--contrast", "b1", "c1") == ([("b1", "c1")], [])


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
