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


def test_analyze_into_a_papers_folder_replaces_its_own_files_and_keeps_hand_made_ones(tmp_path, capsys):
    records = tmp_path / "r.jsonl"
    records.write_text("".join(json.dumps(record(c)) + "\n" for c in ("c0", "c1")))
    paper = tmp_path / "paper"
    (paper / "figures").mkdir(parents=True)
    (paper / "figures" / "hand-made.pdf").write_bytes(b"%PDF by hand")
    (paper / "tables").mkdir()
    (paper / "tables" / "main.tex").write_text("stale")
    (paper / "notes.txt").write_text("mine")
    assert cli_main(["analyze", str(records), "--out", str(paper), "--no-contrasts"]) == 0
    assert (paper / "figures" / "hand-made.pdf").read_bytes() == b"%PDF by hand"
    assert (paper / "notes.txt").read_text() == "mine"
    assert (paper / "tables" / "main.tex").read_text() != "stale"  # the analysis's own file, replaced
    assert "kept 1 file(s)" in capsys.readouterr().out


def test_analyze_refuses_a_folder_where_it_writes_a_file_and_changes_nothing(tmp_path, capsys):
    records = tmp_path / "r.jsonl"
    records.write_text(json.dumps(record("c0")) + "\n")
    (tmp_path / "out" / "summary.json").mkdir(parents=True)
    assert cli_main(["analyze", str(records), "--out", str(tmp_path / "out"), "--no-contrasts"]) == 2
    assert "is a folder where the analysis writes a file" in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["summary.json"]


def test_a_full_disk_during_analyze_leaves_out_unchanged_and_says_so(tmp_path, capsys, monkeypatch):
    import errno

    from geocond.analysis import figures

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    records = tmp_path / "r.jsonl"
    records.write_text(json.dumps(record("c0")) + "\n")
    out = tmp_path / "out"
    (out / "tables").mkdir(parents=True)
    (out / "tables" / "main.tex").write_text("the last analysis")
    monkeypatch.setattr(figures, "make_figures", full_disk)
    assert cli_main(["analyze", str(records), "--out", str(out), "--no-contrasts"]) == 2
    assert f"--out {out}: cannot write the analysis (No space left on device); nothing in {out} was changed" \
        in capsys.readouterr().err
    assert (out / "tables" / "main.tex").read_text() == "the last analysis"
    assert sorted(p.name for p in out.parent.iterdir()) == ["out", "r.jsonl"]  # no temporary folder left
