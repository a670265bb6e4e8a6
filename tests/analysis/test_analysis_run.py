"""``geocond analyze`` replaces its outputs as a whole or not at all: a move that fails at any point
puts back every file it had replaced and removes the new ones, keeps the files it does not write,
and says exactly what changed; where it cannot put a file back, it names the file and the folder
holding the previous version.

Tests run as root, so a ``chmod``-ed folder does not stop a rename: the failure is forced at each
rename in turn (``os.replace`` raising ``EIO`` at its N-th call), the one step that can fail once
everything is built."""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

import pytest

from fixtures.analysis_records import good, grid, write
from geocond.analysis.run import BACKUP_PREFIX, STAGING_PREFIX, move_into_place, run_analysis
from geocond.cli import main as cli_main
from geocond.errors import InputError


def snapshot(folder: Path) -> dict[str, bytes | str]:
    """Every name below ``folder`` (hidden ones too) with its bytes, ``folder`` or its link target."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = f"link to {os.readlink(p)}" if p.is_symlink() else "folder" if p.is_dir() else p.read_bytes()
    return out


@pytest.fixture
def last_and_next(tmp_path):
    """``out``: the last analysis (main records only) and a hand-made file; ``made``: the files of the
    next one (more episodes, and frame records: a figure and a table the last one lacked)."""
    out = tmp_path / "out"
    run_analysis([write(tmp_path / "last.jsonl", grid())], out, contrasts=[])
    (out / "figures" / "hand-made.pdf").write_bytes(b"%PDF by hand")
    (out / "notes.txt").write_text("mine")
    frame = [good("state-rel", experiment="frame", angle_deg=a, episode=e) for a in (0, 90) for e in range(2)]
    nxt = write(tmp_path / "next.jsonl", grid(episodes=range(5)) + frame)
    made = tmp_path / "made"
    run_analysis([nxt], made, contrasts=[])
    new_only = sorted(set(snapshot(made)) - set(snapshot(out)))
    assert any(n.startswith("figures/frame") for n in new_only) and "tables/frame.tex" in new_only
    return out, made, nxt


class FailingReplace:
    """``os.replace`` that fails with EIO at its calls numbered in ``fail_at`` (from 1); ``calls``:
    the (source, destination) of each call. Renames within the staging folder (each file written
    there is renamed from its own temporary) are not counted: they are the building, not the move."""

    def __init__(self, *fail_at: int):
        self.real, self.fail, self.calls = os.replace, set(fail_at), []

    def __call__(self, src, dst, **kw):
        if any(part.startswith(STAGING_PREFIX) for part in Path(dst).parts):
            return self.real(src, dst, **kw)
        self.calls.append((Path(src), Path(dst)))
        if len(self.calls) in self.fail:
            raise OSError(errno.EIO, "Input/output error", str(dst))
        return self.real(src, dst, **kw)


def renames_of_a_move(out: Path, made: Path, tmp_path: Path) -> list[tuple[Path, Path]]:
    """The renames (relative to the trial's folders) a successful move of ``made`` into a copy of ``out`` makes."""
    trial_out, trial_made = tmp_path / "trial-out", tmp_path / "trial-made"
    shutil.copytree(out, trial_out, symlinks=True)
    shutil.copytree(made, trial_made)
    counter = FailingReplace()
    os.replace = counter
    try:
        move_into_place(trial_made, trial_out)
    finally:
        os.replace = counter.real
    return [(src.relative_to(trial_out if src.is_relative_to(trial_out) else trial_made), dst.relative_to(trial_out))
            for src, dst in counter.calls]


def test_a_move_cut_at_any_rename_leaves_the_last_analysis_whole_and_says_what_it_put_back(
        last_and_next, tmp_path, monkeypatch):
    """Before: the files moved until the failure stayed new, the rest old, and the message said nothing of it."""
    out, made, _ = last_and_next
    before = snapshot(out)
    total = len(renames_of_a_move(out, made, tmp_path))
    for n in range(1, total + 1):
        attempt = tmp_path / f"made-{n}"
        shutil.copytree(made, attempt)
        monkeypatch.setattr(os, "replace", FailingReplace(n))
        with pytest.raises(InputError) as err:
            move_into_place(attempt, out)
        monkeypatch.undo()
        assert snapshot(out) == before, f"cut at rename {n}: --out is not the last analysis"
        message = str(err.value)
        assert f"--out {out}: cannot move the analysis into place (Input/output error at " in message
        if n == 1:
            assert message.endswith(f"nothing in {out} was changed")
        else:
            assert message.endswith(f"{out} is as it was"), message
            assert "put back the previous " in message or "removed the new " in message


def test_an_analysis_cut_during_its_moves_keeps_summary_figures_and_tables_old(last_and_next, capsys, monkeypatch):
    """Through the command: summary.json, figures and tables are all the last analysis's after the failure."""
    out, _, nxt = last_and_next
    before = snapshot(out)
    monkeypatch.setattr(os, "replace", FailingReplace(12))
    assert cli_main(["analyze", str(nxt), "--out", str(out), "--no-contrasts"]) == 2
    monkeypatch.undo()
    err = capsys.readouterr().err
    assert snapshot(out) == before
    assert f"{out} is as it was" in err and "put back the previous " in err
    put_back = err.split("put back the previous ")[1].split(" and removed")[0].split(":")[0].split(", ")
    assert "summary.json" in put_back and any(p.startswith("figures/") for p in put_back)


def test_a_file_that_cannot_be_put_back_is_named_with_the_folder_that_holds_it(last_and_next, tmp_path, monkeypatch):
    out, made, _ = last_and_next
    old_summary = (out / "summary.json").read_bytes()
    renames = renames_of_a_move(out, made, tmp_path)
    # Fail at the rename after summary.json is placed; the first put-back (summary.json's) fails too.
    at = next(i for i, (src, dst) in enumerate(renames, 1) if dst == Path("summary.json") and src.name == "summary.json"
              and not src.parts[0].startswith(BACKUP_PREFIX)) + 1
    monkeypatch.setattr(os, "replace", FailingReplace(at, at + 1))
    with pytest.raises(InputError) as err:
        move_into_place(made, out)
    monkeypatch.undo()
    message = str(err.value)
    (backup,) = [p for p in out.iterdir() if p.name.startswith(BACKUP_PREFIX)]
    assert f"could not put back the previous summary.json: {backup} holds them" in message
    assert (backup / "summary.json").read_bytes() == old_summary  # kept, and named in the message
    assert "put back the previous figures/stages.pdf, figures/stages.png;" in message
    assert (out / "figures" / "hand-made.pdf").read_bytes() == b"%PDF by hand" and not (out / "figures" / "frame.png").exists()


def test_an_analysis_into_a_new_folder_that_fails_leaves_no_folder(tmp_path, capsys, monkeypatch):
    out = tmp_path / "new" / "analysis"
    monkeypatch.setattr(os, "replace", FailingReplace(3))
    assert cli_main(["analyze", str(write(tmp_path / "r.jsonl", grid())), "--out", str(out), "--no-contrasts"]) == 2
    monkeypatch.undo()
    assert "removed the new " in capsys.readouterr().err
    assert not out.exists()
