"""Bad input is rejected with a message naming the file and line (or key), and nothing is written."""

from __future__ import annotations

import json
import re

import pytest

from fixtures.analysis_records import good, grid, invalid_placement, write
from geocond.analysis.run import run_analysis
from geocond.cli import main as cli_main
from geocond.errors import InputError


def reject(paths, out, match, **kw):
    with pytest.raises(InputError, match=match) as info:
        run_analysis(paths, out, **kw)
    assert not out.exists(), "nothing may be written for rejected input"
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.tmp")]
    return str(info.value)


def test_missing_field_names_file_line_and_field(tmp_path):
    recs = grid()
    del recs[2]["success"]
    f = write(tmp_path / "r.jsonl", recs)
    msg = reject([f], tmp_path / "out", "missing field 'success'")
    assert f"{f}:3" in msg


@pytest.mark.parametrize("field,value,expected", [
    ("success", 1, "boolean"),
    ("reach", "true", "boolean"),
    ("seed", True, "integer"),
    ("episode", 1.0, "integer"),
    ("condition", 3, "string"),
    ("min_ee_obj_dist", "0.1", "number"),
])
def test_wrong_type_names_file_line_field_and_expectation(tmp_path, field, value, expected):
    recs = grid()
    recs[4][field] = value
    f = write(tmp_path / "r.jsonl", recs)
    msg = reject([f], tmp_path / "out", f"'{field}' must be")
    assert f"{f}:5" in msg and expected in msg


def test_malformed_json_and_unknown_experiment(tmp_path):
    lines = [json.dumps(r) for r in grid()]
    lines.insert(1, "")  # blank lines are fine and still counted for line numbers
    lines[3] = lines[3][:-1]  # truncated object on line 4
    f = write(tmp_path / "r.jsonl", lines)
    assert f"{f}:4" in reject([f], tmp_path / "out", "malformed JSON")
    recs = grid()
    recs[0]["experiment"] = "mian"
    g = write(tmp_path / "s.jsonl", recs)
    assert f"{g}:1" in reject([g], tmp_path / "out", "unknown experiment 'mian'")


def test_frame_record_without_angle_is_rejected(tmp_path):
    f = write(tmp_path / "r.jsonl", grid() + [good(experiment="frame")])
    assert f"{f}:13" in reject([f], tmp_path / "out", "angle_deg")


def test_duplicate_key_names_both_locations(tmp_path):
    a = write(tmp_path / "a.jsonl", grid())
    b = write(tmp_path / "b.jsonl", [good("x"), good("f0", 1, 0, 2, success=False, place=False)])
    msg = reject([tmp_path], tmp_path / "out", "duplicate episode key")
    assert f"{b}:2" in msg and f"{a}:12" in msg
    assert "seed=1" in msg and "episode=2" in msg


def test_duplicate_frame_key_uses_angle(tmp_path):
    recs = [good(experiment="frame", angle_deg=a) for a in (0, 45, 45.0)]
    f = write(tmp_path / "r.jsonl", recs)  # 45 and 45.0 are the same angle
    msg = reject([f], tmp_path / "out", "duplicate episode key")
    assert f"{f}:3" in msg and f"{f}:2" in msg and "angle_deg=45" in msg
    ok = write(tmp_path / "r.jsonl", [good(experiment="frame", angle_deg=a) for a in (0, 45)])
    run_analysis([ok], tmp_path / "fine")


def test_incomplete_pairing_names_contrast_condition_and_key(tmp_path):
    recs = [r for r in grid() if not (r["condition"] == "f0" and r["seed"] == 1 and r["episode"] == 1)]
    f = write(tmp_path / "r.jsonl", recs)
    msg = reject([f], tmp_path / "out", "incomplete pairing")
    assert "f0 vs c0" in msg and "'f0' lacks" in msg and "seed=1 task=0 episode=1" in msg
    assert f"{f}:5" in msg  # where the baseline has it


def test_incomplete_pairing_when_baseline_lacks_key(tmp_path):
    recs = grid() + [good("f0", 5, 0, 0)]
    f = write(tmp_path / "r.jsonl", recs)
    msg = reject([f], tmp_path / "out", "incomplete pairing")
    assert "'c0' lacks" in msg and "seed=5 task=0 episode=0" in msg


def test_absent_baseline_or_contrast_condition(tmp_path):
    f = write(tmp_path / "r.jsonl", grid())
    assert "'zz'" in reject([f], tmp_path / "out", "--baseline zz", baseline="zz")
    msg = reject([f], tmp_path / "out", "--contrast f0 b1", contrasts=[("f0", "b1")])
    assert "'b1'" in msg


def test_rejected_input_leaves_existing_output_untouched(tmp_path):
    out = tmp_path / "out"
    f = write(tmp_path / "r.jsonl", grid())
    run_analysis([f], out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    recs = grid()
    recs[0]["task"] = "0"
    write(f, recs)
    with pytest.raises(InputError):
        run_analysis([f], out)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before


def test_cli_exits_2_with_message_on_stderr(tmp_path, capsys):
    recs = grid()
    recs[1]["success"] = None
    f = write(tmp_path / "r.jsonl", recs)
    out = tmp_path / "out"
    assert cli_main(["analyze", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "geocond analyze: error:" in err and f"{f}:2" in err and "'success'" in err
    assert not out.exists()


def test_missing_path_and_empty_input(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        run_analysis([tmp_path / "nope"], tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no episode records"):
        run_analysis([tmp_path / "empty"], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def no_observation(**over):
    """An episode whose simulator failed at reset, as the rollouts write it."""
    return {**good(**over), "success": False, "reach": False, "grasp": False, "transport": False, "place": False,
            "min_ee_obj_dist": None, "error": "RuntimeError: reset failed", "steps": 0}


def test_an_episode_without_an_observation_is_a_failure_left_out_of_the_distances(tmp_path, capsys):
    recs = grid()
    recs[0] = no_observation(**{k: recs[0][k] for k in ("condition", "seed", "task", "episode")})
    layout = [good(experiment="layout", shift_cm=5, episode=e, min_ee_obj_dist=0.1 * (e + 1)) for e in range(2)]
    layout.append(no_observation(experiment="layout", shift_cm=5, episode=2))
    layout.append(no_observation(experiment="layout", shift_cm=10, episode=0))  # no distance in the group
    frame = [good("state-rel", experiment="frame", angle_deg=0), no_observation(experiment="frame", angle_deg=90)]
    f = write(tmp_path / "r.jsonl", recs + layout + frame)
    out = tmp_path / "out"
    assert cli_main(["analyze", str(f), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["records"] == {"episodes": len(recs) + 6, "no_observation": 4, "invalid_placements": 0}
    assert (out / "figures" / "frame.png").is_file()
    c0 = s["main"]["conditions"]["c0"]
    assert c0["n"] == 6 and c0["errors"] == 1 and c0["successes"] == 3  # 4 of 6, less seed 0 episode 0
    assert s["layout"]["c0"]["5"]["n"] == 3 and s["layout"]["c0"]["5"]["mean_min_dist_m"] == pytest.approx(0.15)
    assert s["layout"]["c0"]["10"]["mean_min_dist_m"] is None
    assert "---" in (out / "tables" / "layout.tex").read_text()
    assert "4 of 18 episodes ended before their first observation" in capsys.readouterr().out




def test_an_invalid_layout_placement_is_left_out_of_n_and_the_distances_and_counted_per_cell(tmp_path, capsys):
    valid = {"valid": True, "attempts": 1, "reasons": []}
    layout = [good(task=t, episode=e, experiment="layout", shift_cm=10, min_ee_obj_dist=0.05 + 0.01 * e + 0.01 * t,
                   displacement={**valid, "requested_cm": 10})
              for t, episodes in ((0, range(3)), (4, range(1))) for e in episodes]
    layout += [invalid_placement(10, 4, e) for e in (1, 2)]  # task 4: two of three cannot be made
    layout += [good(task=t, episode=e, experiment="layout", shift_cm=0, min_ee_obj_dist=0.04)  # no displacement field
               for t in (0, 4) for e in range(3)]
    layout += [invalid_placement(10, t, e, cond="f0") for t in (0, 4) for e in range(3)]  # a cell of none
    layout += [good("f0", 0, t, e, experiment="layout", shift_cm=0) for t in (0, 4) for e in range(3)]
    f = write(tmp_path / "r.jsonl", layout)
    out = tmp_path / "out"
    assert cli_main(["analyze", str(f), "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["records"]["invalid_placements"] == 8
    cell = s["layout"]["c0"]["10"]
    assert (cell["successes"], cell["n"], cell["errors"]) == (3, 4, 0)  # episodes 0, 2 of task 0 and 0 of task 4
    assert cell["mean_min_dist_m"] == pytest.approx((0.05 + 0.06 + 0.07 + 0.09) / 4)  # not the 0.2 start distances
    assert cell["stages_pct"]["reach"] == 100.0 and cell["rate_pct"] == 75.0
    assert (cell["invalid_placements"], cell["invalid_placements_by_task"]) == (2, {"0": 0, "4": 2})
    assert s["layout"]["c0"]["0"]["invalid_placements"] == 0 and s["layout"]["c0"]["0"]["n"] == 6
    none = s["layout"]["f0"]["10"]
    assert (none["successes"], none["n"], none["invalid_placements"]) == (0, 0, 6)
    assert none["rate_pct"] is None and none["mean_min_dist_m"] is None and none["stages_pct"]["reach"] is None
    tex = (out / "tables" / "layout.tex").read_text()
    assert r"\multicolumn{2}{c}{invalid placements}" in tex
    assert r"c0 & 4/6 & 3/4 & 100 & 100 & 0.040 & 0.068 & 0 & 2 \\" in tex
    assert r"f0 & 4/6 & 0/0 & 100 & --- & 0.050 & --- & 0 & 6 \\" in tex
    assert "8 placements could not be made" in tex and "left out of n" in tex
    page = (out / "tables" / "layout.html").read_text()
    assert "invalid placements" in page and "8 placements could not be made" in page
    stdout = capsys.readouterr().out
    assert "8 layout placement(s) could not be made" in stdout and "10: 3/4 (2 invalid)" in stdout


@pytest.mark.parametrize("over,field", [
    ({"error": None}, "'min_ee_obj_dist' is null but 'error' is not set"),
    ({"reach": True}, "'min_ee_obj_dist' is null but a stage is reached"),
])
def test_a_null_distance_is_only_an_errored_episode_without_stages(tmp_path, over, field):
    recs = grid()
    recs[3] = {**no_observation(**{k: recs[3][k] for k in ("condition", "seed", "task", "episode")}), **over}
    f = write(tmp_path / "r.jsonl", recs)
    assert f"{f}:4: field {field}" in reject([f], tmp_path / "out", "null")


@pytest.mark.parametrize("over,expected", [
    ({"min_ee_obj_dist": -0.01}, "field 'min_ee_obj_dist' must be a finite number >= 0"),
    ({"success": True, "place": False}, "field 'place' is false but 'success' is true"),
    ({"success": False, "place": True}, "field 'place' is true but 'success' is false"),
    ({"reach": False, "grasp": True}, "field 'reach' is false but 'grasp' is true"),
    ({"grasp": False, "transport": True}, "field 'grasp' is false but 'transport' is true"),
    ({"success": True, "place": True, "grasp": True, "transport": True, "error": "ValueError: x"},
     "field 'error' is set but 'success' is true"),
    ({"episode": -1}, "field 'episode' must be a non-negative integer"),
    ({"steps": -3}, "field 'steps' must be a non-negative integer"),
    ({"wall_s": "fast"}, "field 'wall_s' must be a finite number >= 0"),
])
def test_impossible_values_are_rejected_naming_file_line_and_field(tmp_path, over, expected):
    recs = grid()
    recs[4].update(over)
    f = write(tmp_path / "r.jsonl", recs)
    assert f"{f}:5: {expected}" in reject([f], tmp_path / "out", re.escape(expected))


def test_a_condition_outside_the_registry_is_rejected_unless_allowed(tmp_path, capsys):
    recs = grid(conds=("c0", "c1")) + grid(conds=("C1",))
    f = write(tmp_path / "r.jsonl", recs)
    msg = reject([f], tmp_path / "out", "not a registered name")
    assert f"{f}:13: field 'condition' is 'C1'" in msg and "c0, c1, c2, f0" in msg and "state-rel" in msg
    assert "--allow-unknown-names" in msg
    out = tmp_path / "out"
    assert cli_main(["analyze", str(f), "--out", str(out), "--allow-unknown-names"]) == 0
    report = capsys.readouterr().out
    assert f"warning: condition 'C1' is not a registered name (6 record(s), first at {f}:13)" in report
    assert "C1" in json.loads((out / "summary.json").read_text())["main"]["conditions"]


def test_an_unknown_knockout_mode_is_rejected(tmp_path):
    recs = grid() + [good("f0", experiment="knockout", knockout=m, episode=e)
                     for e, m in enumerate(("zero", "Zero"))]
    f = write(tmp_path / "r.jsonl", recs)
    msg = reject([f], tmp_path / "out", "field 'knockout' is 'Zero'")
    assert f"{f}:14" in msg and "zero, shuffle" in msg


def test_analyze_out_pointing_at_an_existing_file_is_a_clear_error(tmp_path, capsys):
    f = write(tmp_path / "r.jsonl", grid())
    out = tmp_path / "summary.json"
    out.write_text("keep me")
    assert cli_main(["analyze", str(f), "--out", str(out)]) == 2
    assert f"--out {out}: exists and is not a folder" in capsys.readouterr().err
    assert out.read_text() == "keep me"


def test_analyze_into_an_unwritable_folder_is_a_clear_error(tmp_path, capsys):
    f = write(tmp_path / "r.jsonl", grid())
    blocker = tmp_path / "results"
    blocker.write_text("a file where the output's parent folder should be")
    out = blocker / "analysis"
    assert cli_main(["analyze", str(f), "--out", str(out)]) == 2
    assert f"--out {out}: cannot write in {blocker}" in capsys.readouterr().err


# ---------------------------------------------------------------- training summaries, failed runs
def training_summary(path, **fields):
    obj = {"policy": "f0", "condition": "f0", "seed": 0, "final_l1": 0.3, "converged": True,
           "converged_max_l1": 0.5, **fields}
    obj = {k: v for k, v in obj.items() if v is not Ellipsis}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))
    return path


@pytest.mark.parametrize("fields, expected", [
    ({"final_l1": ...}, "lacks field 'final_l1'"),
    ({"converged": "yes"}, "field 'converged' must be a boolean"),
    ({"seed": -1}, "field 'seed' must be an integer >= 0"),
    ({"policy": ..., "condition": ...}, "lacks field 'condition'"),
    ({"converged_max_l1": "0.5"}, "'converged_max_l1' must be a finite number"),
    ({"trainable_parameters": 6.2e6}, "'trainable_parameters' must be an integer >= 0"),
])
def test_bad_training_summary_names_the_file_and_field(tmp_path, fields, expected):
    f = write(tmp_path / "r.jsonl", grid())
    summary = training_summary(tmp_path / "train" / "summary.json", **fields)
    msg = reject([f], tmp_path / "out", expected, training=[summary])
    assert str(summary) in msg


def test_training_summary_without_policy_is_named_by_its_condition(tmp_path):
    f = write(tmp_path / "r.jsonl", grid())
    summary = training_summary(tmp_path / "train" / "summary.json", policy=..., converged=False)
    result = run_analysis([f], tmp_path / "out", training=[summary])
    assert list(result.summary["training"]) == ["f0"]
    assert result.summary["failed_runs"] == [{"condition": "f0", "seed": 0, "sources": ["training summary"]}]


def test_duplicate_malformed_or_missing_training_summary(tmp_path):
    f = write(tmp_path / "r.jsonl", grid())
    a = training_summary(tmp_path / "a" / "summary.json")
    b = training_summary(tmp_path / "b" / "summary.json")
    msg = reject([f], tmp_path / "out", "second training summary of f0 seed 0", training=[a, b])
    assert str(a) in msg and str(b) in msg
    b.write_text("{not json")
    assert str(b) in reject([f], tmp_path / "out", "malformed JSON", training=[b])
    reject([f], tmp_path / "out", "no such training summary", training=[tmp_path / "nope.json"])
    (tmp_path / "empty").mkdir()
    reject([f], tmp_path / "out", "no summary.json", training=[tmp_path / "empty"])


def test_declared_failed_run_must_name_a_condition_and_seed_of_the_records(tmp_path, capsys):
    f = write(tmp_path / "r.jsonl", grid())
    msg = reject([f], tmp_path / "out", "--failed-run f0:5", failed_runs=[("f0", 5)])
    assert "seed 5" in msg and "seeds present: 0, 1" in msg
    assert "'b1'" in reject([f], tmp_path / "out", "--failed-run b1:0", failed_runs=[("b1", 0)])
    out = tmp_path / "out"
    assert cli_main(["analyze", str(f), "--out", str(out), "--failed-run", "f0"]) == 2
    assert "expected CONDITION:SEED, e.g. b1:0" in capsys.readouterr().err
    assert not out.exists()


def test_identity_pair_key_and_key_text_are_parts_of_the_records_key():
    from geocond.records import describe_key, identity_key, key_text, parse_record

    rec = parse_record(good(experiment="layout", seed=2, task=4, episode=7, shift_cm=2.5), "r.jsonl:1")
    assert rec.key_fields == {"experiment": "layout", "condition": "c0", "seed": 2, "task": 4, "episode": 7,
                              "shift_cm": 2.5}
    assert rec.key == ("layout", "c0", 2, 4, 7, None, 2.5, None)
    # the within-cell identity keys the trajectory files: the record's line gives the same one
    assert rec.identity == identity_key(rec.to_json()) == ("layout", 2, 7, None, 2.5, None)
    assert rec.pair_key == (2, 4, 7)
    assert key_text(rec) == "experiment=layout,condition=c0,seed=2,task=4,episode=7,shift_cm=2.5"
    assert describe_key(rec) == "(experiment=layout, condition=c0, seed=2, task=4, episode=7, shift_cm=2.5)"
