"""A cell's ``.partial`` records and the ``geocond evaluate`` command's input checks, without the
simulator: partial files are written by hand (the rollouts themselves are in evaluate/test_evaluate_rollout.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fixtures.cells import provenance, record, trajectory
from fixtures.locks import held_by_another_process
from geocond.cli import main as cli_main
from geocond.errors import GeocondError, InputError
from geocond.evaluate.partial import CellOutput
from geocond.evaluate.trajectory_files import read_trajectories, trajectory_path, write_chunk
from geocond.records import identity_key


def identities(episodes):
    return [identity_key({"experiment": "main", "seed": 0, "episode": e}) for e in episodes]




def write_partial(out, records) -> None:
    """Partial records as a killed evaluation leaves them: each with its trajectory chunk."""
    with CellOutput(out, lambda s: None) as cell:
        for rec in records:
            cell.append(rec, trajectory(fill=rec.episode))


def test_partial_records_made_with_another_horizon_are_not_reused(tmp_path):
    out = tmp_path / "cell.jsonl"
    old = provenance(max_steps=30)
    write_partial(out, [record(3, old), record(7, old)])
    logs = []
    with CellOutput(out, logs.append) as cell:
        assert cell.reusable(provenance(max_steps=10), identities([3, 7])) == {}
    assert "reused 0 of 2 records" in logs[0]
    assert ("discarded 2 records made with other settings: eval_settings.sim.max_steps: 30 in the partial "
            "record, 10 now") in logs[1]
    with CellOutput(out, logs.append) as cell:
        reused = cell.reusable(old, identities([3, 7]))
    assert sorted(r.episode for r in reused.values()) == [3, 7] and logs[-1].endswith("reused 2 of 2 records "
                                                                                       f"from {cell.partial}")


def test_partial_records_of_another_task_checkpoint_or_without_settings_are_not_reused(tmp_path):
    out = tmp_path / "cell.jsonl"
    now = provenance()
    other_task = record(1, {**now, "task": 4})
    other_sha = record(2, provenance(sha="def"))
    no_settings = record(3, {k: v for k, v in now.items() if k != "eval_settings"})  # an older geocond's
    same = record(4, now)
    write_partial(out, [other_task, other_sha, no_settings, same])
    logs = []
    with CellOutput(out, logs.append) as cell:
        reused = cell.reusable(now, identities([1, 2, 3, 4]))
    assert list(reused.values()) == [same]
    assert "reused 1 of 4" in logs[0] and "discarded 3 records" in logs[1]
    assert "task: 4 in the partial record, 0 now" in logs[1]
    assert 'checkpoint_sha256: "def" in the partial record, "abc" now' in logs[1]
    assert "eval_settings: absent in the partial record" in logs[1]


def test_a_partial_file_cut_off_in_its_last_line_drops_that_line_with_a_warning(tmp_path):
    out = tmp_path / "cell.jsonl"
    partial = out.with_name("cell.jsonl.partial")
    prov = provenance()
    first, cut = record(3, prov).to_line(), record(7, prov).to_line()
    partial.write_text(first + cut[: len(cut) // 2])
    logs = []
    with CellOutput(out, logs.append) as cell:
        assert [r.episode for r in cell.partial_records] == [3]
        cell.append(record(7, prov), trajectory())  # the rerun episode starts a line of its own
    assert f"warning: {partial}:2: dropped an incomplete last line" in logs[0]
    assert partial.read_text() == first + cut
    with CellOutput(out, logs.append) as cell:
        assert [r.episode for r in cell.partial_records] == [3, 7]


def test_a_complete_last_record_without_its_newline_is_kept(tmp_path):
    out = tmp_path / "cell.jsonl"
    partial = out.with_name("cell.jsonl.partial")
    prov = provenance()
    partial.write_text(record(3, prov).to_line().rstrip("\n"))
    with CellOutput(out, print) as cell:
        assert [r.episode for r in cell.partial_records] == [3]
        cell.append(record(7, prov), trajectory())
    assert [json.loads(line)["episode"] for line in partial.read_text().splitlines()] == [3, 7]


def test_a_corrupt_line_before_the_last_one_is_an_error_naming_file_and_line(tmp_path):
    out = tmp_path / "cell.jsonl"
    partial = out.with_name("cell.jsonl.partial")
    prov = provenance()
    text = record(1, prov).to_line() + record(2, prov).to_line()[:40] + "\n" + record(3, prov).to_line()
    partial.write_text(text)
    with pytest.raises(InputError, match="malformed JSON") as info:
        with CellOutput(out, print):
            pass
    assert f"{partial}:2" in str(info.value)
    assert partial.read_text() == text  # nothing deleted
    partial.write_text(record(1, prov).to_line() + json.dumps({**record(2, prov).to_json(), "seed": "0"}) + "\n")
    with pytest.raises(InputError, match=f"{partial}:2: field 'seed'"):
        with CellOutput(out, print):
            pass


def test_a_resumed_cell_completes_with_the_trajectories_stored_with_its_reused_records(tmp_path):
    out = tmp_path / "cell.jsonl"
    prov = provenance()
    write_partial(out, [record(3, prov), record(7, prov)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.jsonl.partial", "cell.jsonl.partial.traj"]
    with CellOutput(out, print) as cell:
        reused = cell.reusable(prov, identities([7, 3, 5]))
        assert sorted(r.episode for r in reused.values()) == [3, 7]
        fresh = record(5, prov, steps=4)
        cell.append(fresh, trajectory(4, fill=5))
        order = [reused[identities([7])[0]], fresh, reused[identities([3])[0]]]
        cell.complete(order, [cell.reused_trajectories[identities([7])[0]], trajectory(4, fill=5),
                              cell.reused_trajectories[identities([3])[0]]])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.jsonl", "cell.traj.npz"]
    stored = read_trajectories(trajectory_path(out))
    assert list(stored) == identities([7, 5, 3])  # the records' order
    for episode, steps in ((7, 2), (5, 4), (3, 2)):
        traj = stored[identities([episode])[0]]
        assert traj.steps == steps and traj.actions.dtype == np.float32
        assert np.all(traj.poses == episode)  # each episode's own trajectory, not another's


def test_a_partial_record_without_the_trajectory_made_with_it_is_rerun(tmp_path):
    """A kill between chunk and record, or a later run of the same episode with other settings,
    leaves a record whose chunk is missing or holds another record: that episode reruns."""
    out = tmp_path / "cell.jsonl"
    prov = provenance()
    write_partial(out, [record(3, prov), record(7, prov)])
    with CellOutput(out, print) as cell:
        cell.chunk_path(identities([3])[0]).unlink()  # a chunk lost
        # episode 7 rerun with other settings, killed after its chunk and before its record
        write_chunk(cell.chunk_path(identities([7])[0]), record(7, provenance(max_steps=30)).to_json(), trajectory())
    logs = []
    with CellOutput(out, logs.append) as cell:
        assert cell.reusable(prov, identities([3, 7])) == {}
    assert "reused 0 of 2 records" in logs[0]
    assert any("discarded 2 records without their trajectory" in line for line in logs), logs


def test_a_cell_without_readable_trajectories_is_a_clear_error(tmp_path):
    bad = tmp_path / "cell.traj.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(InputError, match=f"{bad}: not a readable trajectories file"):
        read_trajectories(bad)
    with pytest.raises(InputError, match="no such trajectories file"):
        read_trajectories(tmp_path / "missing.traj.npz")
    np.savez_compressed(bad, format=np.array("geocond-trajectories/1"), keys=np.array(['["main", 0, 3, null, null, null]']),
                        actions_0=np.zeros((2, 7), np.float32), poses_0=np.zeros((2, 21), np.float32),
                        gripper_0=np.zeros((2, 2), np.float32))
    with pytest.raises(InputError, match="2 actions with 2 poses"):
        read_trajectories(bad)


def test_a_run_that_stops_before_its_first_record_leaves_no_partial_file(tmp_path):
    out = tmp_path / "sub" / "cell.jsonl"
    with CellOutput(out, print):
        assert out.with_name("cell.jsonl.partial").exists()
    assert list(out.parent.iterdir()) == []


EVALUATE = ["evaluate", "--experiment", "main", "--policy", "no-such-policy", "--task", "0", "--seed", "0",
            "--manifest", "no-such-manifest.json"]


def test_a_second_evaluate_on_the_same_out_fails_at_once_naming_the_locked_file(tmp_path, capsys):
    out = tmp_path / "cell.jsonl"
    with held_by_another_process("from geocond.evaluate.partial import CellOutput", "CellOutput(sys.argv[1], print)", out):
        assert cli_main(EVALUATE + ["--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"{out}.partial: locked by another geocond evaluate" in err
        with pytest.raises(GeocondError, match="locked"):
            with CellOutput(out, print):
                pass


def test_evaluate_into_an_unwritable_folder_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "results"
    blocker.write_text("a file where the output folder should be")
    out = blocker / "eval" / "cell.jsonl"
    assert cli_main(EVALUATE + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"--out {out}: cannot create the folder {out.parent}" in err


@pytest.mark.parametrize("value", ["0", "-1", "two"])
def test_evaluate_rejects_episodes_that_are_not_a_positive_number(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as info:
        cli_main(EVALUATE + ["--episodes", value, "--out", str(tmp_path / "cell.jsonl")])
    assert info.value.code == 2
    assert "argument --episodes: expected a whole number >= 1" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_a_cell_completed_by_a_job_that_then_fails_is_continued_from_its_kept_partial_records(tmp_path):
    # A multi-task evaluation job completes its cells one by one but keeps their partial files
    # until the last is done: if the job then fails, Snakemake deletes every output of it, and the
    # rerun must not roll out the completed cell's episodes again.
    out = tmp_path / "task0.jsonl"
    prov = provenance()
    with CellOutput(out, lambda s: None) as cell:
        recs = [record(3, prov), record(7, prov)]
        for rec in recs:
            cell.append(rec, trajectory(fill=rec.episode))
        cell.complete(recs, [trajectory(fill=3), trajectory(fill=7)], keep_partial=True)
    assert out.is_file() and out.with_name("task0.jsonl.partial").is_file()
    out.unlink()
    trajectory_path(out).unlink()  # what Snakemake does with a failed job's outputs
    logs = []
    with CellOutput(out, logs.append) as cell:
        assert sorted(r.episode for r in cell.reusable(prov, identities([3, 7])).values()) == [3, 7]
        cell.discard_partial()
    assert list(tmp_path.iterdir()) == []


def test_evaluate_needs_one_out_file_per_task_before_loading_anything(tmp_path, capsys):
    args = list(EVALUATE)
    args.insert(args.index("--task") + 2, "8")  # --task 0 8
    assert cli_main(args + ["--out", str(tmp_path / "task0.jsonl")]) == 2
    assert "1 --experiment x 2 --task values but 1 --out files (one per experiment and task" in capsys.readouterr().err
    assert cli_main(args + ["--out", str(tmp_path / "a.jsonl"), str(tmp_path / "a.jsonl")]) == 2
    assert "must not repeat a task or a file" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_evaluate_of_several_experiments_needs_their_out_files_and_episodes_before_loading_anything(tmp_path, capsys):
    args = list(EVALUATE)
    args[args.index("main") + 1:args.index("main") + 1] = ["fit"]  # --experiment main fit
    outs = [str(tmp_path / f"{e}.jsonl") for e in ("main", "fit")]
    assert cli_main(args + ["--out", outs[0]]) == 2
    assert "2 --experiment x 1 --task values but 1 --out files" in capsys.readouterr().err
    assert cli_main(args + ["--episodes", "3", "--out", *outs]) == 2
    assert "--episodes 3: expected one value per --experiment (2: main fit)" in capsys.readouterr().err
    both = [a if a != "fit" else "layout" for a in args]
    both[both.index("main")] = "knockout"
    assert cli_main(both + ["--variants", "zero", "--out", *outs]) == 2
    assert "knockout and layout both take --variants" in capsys.readouterr().err
    assert cli_main([a if a != "fit" else "main" for a in args] + ["--out", *outs]) == 2
    assert "an experiment twice" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
