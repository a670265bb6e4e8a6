"""Record fields that become parts of file paths (videos, trajectory figures, the analysis's names)
must be registered names, or with --allow-unknown-names plain file-name components: a record
cannot make a command write outside the folder it was given."""

from __future__ import annotations

import json

import pytest

from geocond.cli import main as cli_main


def record(condition: str) -> dict:
    return {"experiment": "main", "condition": condition, "seed": 0, "task": 0, "episode": 0, "success": False,
            "reach": False, "grasp": False, "transport": False, "place": False, "min_ee_obj_dist": 0.2}


@pytest.mark.parametrize("condition", ["../../../../X", "/tmp/X", ".hidden"])
@pytest.mark.parametrize("command", ["videos", "trajectories"])
def test_a_record_whose_name_is_a_path_writes_nothing_anywhere(tmp_path, capsys, command, condition):
    records = tmp_path / "in" / "cell.jsonl"
    records.parent.mkdir()
    records.write_text(json.dumps(record(condition)) + "\n")
    out = tmp_path / "deep" / "er" / "out"
    before = sorted(p for p in tmp_path.rglob("*"))
    assert cli_main([command, str(records), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"field 'condition': {condition!r} cannot name a file" in err
    assert sorted(p for p in tmp_path.rglob("*")) == before  # nothing written, inside or outside --out


def test_the_analysis_keeps_unknown_names_that_are_plain_components_and_refuses_paths(tmp_path, capsys):
    records = tmp_path / "r.jsonl"
    records.write_text("".join(json.dumps(record(c)) + "\n" for c in ("c0", "my-condition")))
    assert cli_main(["analyze", str(records), "--out", str(tmp_path / "a"), "--allow-unknown-names",
                     "--no-contrasts"]) == 0
    records.write_text("".join(json.dumps(record(c)) + "\n" for c in ("c0", "../x")))
    assert cli_main(["analyze", str(records), "--out", str(tmp_path / "b"), "--allow-unknown-names",
                     "--no-contrasts"]) == 2
    assert "'../x' cannot name a file" in capsys.readouterr().err
