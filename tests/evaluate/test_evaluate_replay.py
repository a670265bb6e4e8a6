"""Replaying recorded episodes from their stored actions: the replay reproduces the record, and the
videos show it. The episodes are recorded by the real rollout (evaluate_cell) with the scripted
expert as the controller, so that they reach the stages (a tiny random policy reaches none). The
fit and frame episodes start from training demonstrations' first states (short expert demos
written in both layouts: ours, and LIBERO's official one, whose scenes come from model_file)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from fixtures.expert_runner import ExpertRunner
from geocond.cli import main as cli_main
from geocond.data.expert import rollout_to_demo, run_expert
from geocond.data.hdf5 import write_demos
from geocond.errors import InputError
from geocond.evaluate.episode import load_demo_starts, record_start, start_scene
from geocond.evaluate.replay import (
    POSITION_TOLERANCE_M,
    final_object_deviation,
    find_episode,
    gripper_deviation,
    load_episode,
    position_deviation,
    replay_differences,
    replay_episode,
    replay_sim_config,
)
from geocond.evaluate.rollout import EpisodeSpec, evaluate_cell, run_episode
from geocond.evaluate.trajectory_files import read_trajectories, trajectory_path, write_trajectories
from geocond.experiments import EpisodeVariant
from geocond.records import identity_key, load_records
from geocond.sim.configuration import SimConfig
from geocond.sim.env import LiberoTaskEnv

pytestmark = pytest.mark.sim
torch.set_num_threads(1)




@pytest.fixture(scope="module")
def demo_files(tmp_path_factory):
    """Two short task-0 expert demos (from init states 2 and 5, seed 7), written in both layouts:
    ``{"geocond": path, "official": path}`` and the demos."""
    folder = tmp_path_factory.mktemp("demos")
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=10)) as env:
        demos = [rollout_to_demo(env, run_expert(env, init, seed=7, max_steps=3), init, 7) for init in (2, 5)]
        for layout in ("geocond", "official"):
            write_demos(folder / f"{layout}.hdf5", demos, task_id=0, instruction=env.instruction,
                        problem_name=env.problem_name, bddl_file_name=env.bddl_file, layout=layout)
    return {layout: folder / f"{layout}.hdf5" for layout in ("geocond", "official")}, demos


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, demo_files):
    """Cells of four experiments on task 0: main (episode 1 succeeds; it runs after episode 3 in
    the same simulator), layout (5 cm displacement), frame (relabeled by 90 degrees; from our demo
    demo_1's first state, after the layout cell in the same simulator) and fit (from the official
    demos' first states: demo_1's scene is the same model_file as demo_0's)."""
    folder = tmp_path_factory.mktemp("records")
    files, _ = demo_files
    ours, official = (load_demo_starts(files[layout], [0, 1]) for layout in ("geocond", "official"))
    quiet = lambda s: None  # noqa: E731
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=120)) as env:
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("main", 3, 0), EpisodeSpec("main", 1, 0)],
                      {"condition": "c0", "task": 0}, folder / "main.jsonl", log=quiet)
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=25)) as env:
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("layout", 1, 0, 0), EpisodeSpec("layout", 1, 0, 5)],
                      {"condition": "c0", "task": 0}, folder / "layout.jsonl", log=quiet)
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("frame", 1, 0, 0, start=ours[1]),
                                             EpisodeSpec("frame", 1, 0, 90, start=ours[1])],
                      {"condition": "state-abs", "task": 0, "init_states_from": "train_demos"},
                      folder / "frame.jsonl", log=quiet)
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=25)) as env:
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("fit", 0, 0, start=official[0]),
                                             EpisodeSpec("fit", 1, 0, start=official[1])],
                      {"condition": "c0", "task": 0, "init_states_from": "train_demos"},
                      folder / "fit.jsonl", log=quiet)
    return folder


def test_every_record_has_its_trajectory_beside_it(recorded):
    for name in ("main", "layout", "frame", "fit"):
        records = load_records([recorded / f"{name}.jsonl"])
        stored = read_trajectories(trajectory_path(recorded / f"{name}.jsonl"))
        assert list(stored) == [identity_key(r.to_json()) for r in records]
        for rec in records:
            traj = stored[identity_key(rec.to_json())]
            assert traj.actions.shape == (rec.steps, 7) and traj.poses.shape == (rec.steps + 1, 21)
            assert traj.actions.dtype == traj.poses.dtype == np.float32


@pytest.mark.parametrize("cell, key", [("main", "episode=1"), ("layout", "shift_cm=5"), ("frame", "angle_deg=90"),
                                       ("fit", "episode=1")])
def test_a_replay_reproduces_the_recorded_success_stages_and_final_object_pose(recorded, cell, key):
    rec, traj = load_episode(recorded / f"{cell}.jsonl", key)
    if cell == "main":
        assert rec.success and rec.grasp and rec.transport  # a replay with something to reproduce
    # A fresh simulator (the recording one had run other episodes before), without cameras.
    with LiberoTaskEnv(rec.task, replay_sim_config(rec, 32, cameras=())) as env:
        replayed = replay_episode(env, rec, traj)
    assert replay_differences(rec, traj, replayed) == []
    assert {s: replayed.outcome[s] for s in ("success", "reach", "grasp", "transport", "place")} == {
        s: rec.stage(s) for s in ("success", "reach", "grasp", "transport", "place")}
    # Deterministic on one MuJoCo build: bit for bit, within the tolerance replay_differences allows.
    assert final_object_deviation(traj, replayed.trajectory) == 0.0
    assert position_deviation(traj, replayed.trajectory) == 0.0
    assert gripper_deviation(traj, replayed.trajectory) == 0.0


def test_a_replay_of_other_actions_is_reported_as_differing(recorded):
    rec, traj = load_episode(recorded / "main.jsonl", "episode=1")
    traj.actions[:, 6] = -1.0  # never close the gripper: no grasp, no success
    with LiberoTaskEnv(rec.task, replay_sim_config(rec, 32, cameras=())) as env:
        problems = replay_differences(rec, traj, replay_episode(env, rec, traj))
    assert any(p.startswith("success: True recorded, False replayed") for p in problems), problems
    assert any(p.startswith("positions deviate") for p in problems), problems


def test_a_replay_of_an_edited_gripper_command_is_reported_as_differing(recorded, tmp_path, capsys):
    """Flipping the last stored gripper command moves the fingers (mm) but nothing else beyond the
    position tolerance: the finger positions are compared too, so the replay names them and exits 1;
    the cell's unedited episode still reproduces (exit 0)."""
    import shutil

    cell = tmp_path / "main.jsonl"
    shutil.copy(recorded / "main.jsonl", cell)
    stored = read_trajectories(trajectory_path(recorded / "main.jsonl"))
    edited = stored[find_episode(load_records([cell]), "episode=1", str(cell)).identity]
    edited.actions[-1, 6] = -edited.actions[-1, 6]
    write_trajectories(trajectory_path(cell), list(stored.items()))

    rec, traj = load_episode(cell, "episode=1")
    assert traj.actions[-1, 6] == edited.actions[-1, 6]
    with LiberoTaskEnv(rec.task, replay_sim_config(rec, 32, cameras=())) as env:
        replayed = replay_episode(env, rec, traj)
    # The case the poses alone let through: every position within the tolerance, the fingers not.
    assert position_deviation(traj, replayed.trajectory) <= POSITION_TOLERANCE_M
    assert gripper_deviation(traj, replayed.trajectory) > 100 * POSITION_TOLERANCE_M
    problems = replay_differences(rec, traj, replayed)
    assert len(problems) == 1 and problems[0].startswith("gripper finger positions deviate by up to "), problems
    assert f"after step {rec.steps}" in problems[0] and f"tolerance {POSITION_TOLERANCE_M} m" in problems[0]

    assert cli_main(["replay", str(cell), "--episode", "episode=1", "--out", str(tmp_path / "edited.mp4"),
                     "--size", "32", "--frame-every", "50"]) == 1
    err = capsys.readouterr().err
    assert "DIFFERS from the record: gripper finger positions deviate" in err, err
    assert (tmp_path / "edited.mp4").stat().st_size > 0  # the video is written anyway
    assert cli_main(["replay", str(cell), "--episode", "episode=3", "--out", str(tmp_path / "unedited.mp4"),
                     "--size", "32", "--frame-every", "50"]) == 0
    assert "reproduces the record" in capsys.readouterr().err


def test_geocond_replay_writes_a_video_of_both_cameras_with_the_overlay(recorded, tmp_path, capsys):
    import imageio.v2 as imageio

    from geocond.evaluate.videos import band_height

    out = tmp_path / "episode.mp4"
    assert cli_main(["replay", str(recorded / "main.jsonl"), "--episode", "episode=1", "--out", str(out),
                     "--size", "64", "--frame-every", "10"]) == 0
    assert "reproduces the record" in capsys.readouterr().err
    rec, _ = load_episode(recorded / "main.jsonl", "episode=1")
    with imageio.get_reader(out, format="FFMPEG") as reader:
        frames = [f for f in reader]
        fps = reader.get_meta_data()["fps"]
    assert len(frames) == 1 + rec.steps // 10 + (rec.steps % 10 > 0)  # step 0, every 10th, the last
    assert fps == 2.0
    assert frames[0].shape == (64 + band_height(64), 128, 3)
    first = frames[0].astype(float)
    assert np.abs(first[:64, :64] - first[:64, 64:]).mean() > 10  # two different cameras
    assert first[64:].std() > 5  # the caption band holds text
    assert np.abs(frames[-1][:64].astype(float) - first[:64]).mean() > 1  # the scene moved


def test_an_episode_key_names_exactly_one_episode(recorded, capsys):
    records = load_records([recorded])
    assert find_episode(records, "condition=state-abs,angle_deg=90", "recs").level == 90
    with pytest.raises(InputError, match="matches 2 episodes; name more fields") as info:
        find_episode(records, "experiment=layout", "recs")
    assert "experiment=layout,condition=c0,seed=0,task=0,episode=1,shift_cm=5" in str(info.value)
    with pytest.raises(InputError, match="no episode matches --episode '42'"):
        find_episode(records, "42", "recs")
    with pytest.raises(InputError, match="'colour=red' is not FIELD=VALUE"):
        find_episode(records, "colour=red", "recs")
    assert cli_main(["replay", str(recorded / "frame.jsonl"), "--list"]) == 0
    listed = capsys.readouterr().out.splitlines()
    assert [line.split("\t")[0] for line in listed] == [
        "experiment=frame,condition=state-abs,seed=0,task=0,episode=1,angle_deg=0",
        "experiment=frame,condition=state-abs,seed=0,task=0,episode=1,angle_deg=90"]


def test_the_workflow_videos_film_the_first_episode_of_each_variant(recorded, tmp_path):
    """A state-only cell (evaluated without cameras) and a layout cell: one video and page per variant."""
    from geocond.evaluate.videos import cell_videos

    pages = cell_videos([recorded / "frame.jsonl", recorded / "layout.jsonl"], tmp_path / "videos", size=32,
                        frame_every=8, log=lambda s: None)
    names = sorted(str(p.relative_to(tmp_path / "videos")) for p in pages)
    records = {(r.experiment, r.level): r for r in load_records([recorded])}
    outcome = {k: "success" if r.success else "failure" for k, r in records.items()}
    assert names == sorted([
        f"c0/seed0/task0/shift0cm/episode1-{outcome[('layout', 0)]}.html",
        f"c0/seed0/task0/shift5cm/episode1-{outcome[('layout', 5)]}.html",
        f"state-abs/seed0/task0/angle0/episode1-{outcome[('frame', 0)]}.html",
        f"state-abs/seed0/task0/angle90/episode1-{outcome[('frame', 90)]}.html",
    ])
    for page in pages:
        text = page.read_text()
        assert '<video controls' in text and 'src="data:video/mp4;base64,' in text
        assert "reproduces the record" in text and page.with_suffix(".mp4").stat().st_size > 1000
    summary = json.loads((tmp_path / "videos/videos.json").read_text())
    assert [s["check"] for s in summary] == [[]] * 4
    steps = records[("frame", 90)].steps
    assert summary[1]["frames"] == 1 + math.ceil(steps / 8)


@pytest.mark.parametrize("layout", ["geocond", "official"])
def test_a_fit_or_frame_rollout_starts_at_its_training_demonstrations_first_state(demo_files, layout):
    """Not at a benchmark state looked up by id: at the demo's own states[0], in its scene (our
    demos: reset with their init state and seed; official ones: their model_file), unsettled, so the
    first observation is the demo's first frame, whatever the simulator ran before."""
    files, demos = demo_files
    starts = load_demo_starts(files[layout], [1, 0])
    assert [s.demo for s in starts] == [1, 0]
    assert (starts[0].init_state_id, starts[0].model_file is None) == ((5, True) if layout == "geocond" else (None, False))
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=3)) as env:
        env.reset(9, seed=3)  # another episode ran before
        obs, disp = start_scene(env, 1, 3, EpisodeVariant(), starts[0])
        assert disp is None and env.t == 0
        np.testing.assert_array_equal(env.get_state(), demos[1].states[0])  # no settling steps after it
        # Official scenes are rebuilt from XML, whose floats are rounded: the poses agree to 1e-6.
        np.testing.assert_allclose(obs.poses(), demos[1].poses[0], rtol=0, atol=1e-6)
        out = run_episode(env, ExpertRunner(0), EpisodeSpec("frame", 1, seed=3, variant=45, start=starts[0]))
    assert out["error"] is None and out["steps"] == 3
    np.testing.assert_allclose(out["trajectory"].poses[0], demos[1].poses[0], rtol=0, atol=1e-6)  # float32
    assert out["details"]["start_state"] == {"demos_file": str(files[layout]), "sha256": starts[0].sha256,
                                             "init_state_id": 5 if layout == "geocond" else None}


def test_a_training_start_episode_is_named_by_its_demo_and_needs_its_start(demo_files):
    files, _ = demo_files
    (start,) = load_demo_starts(files["official"], [1])
    with pytest.raises(InputError, match="starts from a training demonstration's first state"):
        EpisodeSpec("fit", 1, 0)
    with pytest.raises(InputError, match="takes no demonstration start"):
        EpisodeSpec("main", 1, 0, start=start)
    with pytest.raises(InputError, match="its demo's index"):
        EpisodeSpec("fit", 0, 0, start=start)


def test_a_replay_refuses_a_demos_file_whose_demo_no_longer_starts_there(recorded, demo_files, tmp_path):
    import dataclasses
    import shutil

    rec, _ = load_episode(recorded / "fit.jsonl", "episode=1")
    assert rec.extra["init_states_from"] == "train_demos" and record_start(rec).demo == 1
    files, _ = demo_files
    other = tmp_path / "ours.hdf5"
    shutil.copy(files["geocond"], other)  # the same states[0], another way to rebuild the scene
    moved = dataclasses.replace(rec, extra={**rec.extra, "start_state": {**rec.extra["start_state"],
                                                                         "demos_file": str(other)}})
    with pytest.raises(InputError, match="no longer starts where the episode started"):
        record_start(moved)
    gone = dataclasses.replace(rec, extra={**rec.extra, "start_state": {**rec.extra["start_state"],
                                                                        "demos_file": str(tmp_path / "x.hdf5")}})
    with pytest.raises(InputError, match="cannot be read: .*demonstration file not found"):
        record_start(gone)
    bare = dataclasses.replace(rec, extra={k: v for k, v in rec.extra.items() if k != "start_state"})
    with pytest.raises(InputError, match="field 'start_state' missing"):
        record_start(bare)
