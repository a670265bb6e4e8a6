"""Replaying recorded episodes from their stored actions: the replay reproduces the record, and the
videos show it. The episodes are recorded by the real rollout (evaluate_cell) with the scripted
expert as the controller, so that they reach the stages (a tiny random policy reaches none)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from geocond.cli import main as cli_main
from geocond.data.expert import WaypointExpert
from geocond.errors import InputError
from geocond.evaluate.replay import (find_episode, final_object_deviation, load_episode, position_deviation,
                                     replay_differences, replay_episode, replay_sim_config)
from geocond.evaluate.rollout import EpisodeSpec, evaluate_cell
from geocond.evaluate.trajectory import read_trajectories, trajectory_path
from geocond.records import identity_key, load_records
from geocond.sim.configuration import SimConfig
from geocond.sim.env import LiberoTaskEnv

pytestmark = pytest.mark.sim
torch.set_num_threads(1)


class ExpertRunner:
    """The scripted expert (privileged poses) in the rollout's runner interface."""

    queries_next = True  # it acts on every frame

    def __init__(self, task: int):
        self.task = task

    def start(self, instruction, knockout=None, rng=None):
        self.expert = WaypointExpert(self.task)

    def act(self, obs):
        return self.expert.act(obs)

    def executed(self, action):
        pass


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Cells of three experiments on task 0: main (episode 1 succeeds; it runs after episode 3 in
    the same simulator), layout (5 cm displacement) and frame (relabeled by 90 degrees)."""
    folder = tmp_path_factory.mktemp("records")
    quiet = lambda s: None  # noqa: E731
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=120)) as env:
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("main", 3, 0), EpisodeSpec("main", 1, 0)],
                      {"condition": "c0", "task": 0}, folder / "main.jsonl", log=quiet)
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=25)) as env:
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("layout", 1, 0, 0), EpisodeSpec("layout", 1, 0, 5)],
                      {"condition": "c0", "task": 0}, folder / "layout.jsonl", log=quiet)
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("frame", 2, 0, 0), EpisodeSpec("frame", 2, 0, 90)],
                      {"condition": "state-abs", "task": 0}, folder / "frame.jsonl", log=quiet)
    return folder


def test_every_record_has_its_trajectory_beside_it(recorded):
    for name in ("main", "layout", "frame"):
        records = load_records([recorded / f"{name}.jsonl"])
        stored = read_trajectories(trajectory_path(recorded / f"{name}.jsonl"))
        assert list(stored) == [identity_key(r.to_json()) for r in records]
        for rec in records:
            traj = stored[identity_key(rec.to_json())]
            assert traj.actions.shape == (rec.steps, 7) and traj.poses.shape == (rec.steps + 1, 21)
            assert traj.actions.dtype == traj.poses.dtype == np.float32


@pytest.mark.parametrize("cell, key", [("main", "episode=1"), ("layout", "shift_cm=5"), ("frame", "angle_deg=90")])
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


def test_a_replay_of_other_actions_is_reported_as_differing(recorded):
    rec, traj = load_episode(recorded / "main.jsonl", "episode=1")
    traj.actions[:, 6] = -1.0  # never close the gripper: no grasp, no success
    with LiberoTaskEnv(rec.task, replay_sim_config(rec, 32, cameras=())) as env:
        problems = replay_differences(rec, traj, replay_episode(env, rec, traj))
    assert any(p.startswith("success: True recorded, False replayed") for p in problems), problems
    assert any(p.startswith("positions deviate") for p in problems), problems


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
        "experiment=frame,condition=state-abs,seed=0,task=0,episode=2,angle_deg=0",
        "experiment=frame,condition=state-abs,seed=0,task=0,episode=2,angle_deg=90"]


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
        f"state-abs/seed0/task0/angle0/episode2-{outcome[('frame', 0)]}.html",
        f"state-abs/seed0/task0/angle90/episode2-{outcome[('frame', 90)]}.html",
    ])
    for page in pages:
        text = page.read_text()
        assert '<video controls' in text and 'src="data:video/mp4;base64,' in text
        assert "reproduces the record" in text and page.with_suffix(".mp4").stat().st_size > 1000
    summary = json.loads((tmp_path / "videos/videos.json").read_text())
    assert [s["check"] for s in summary] == [[]] * 4
    steps = records[("frame", 90)].steps
    assert summary[1]["frames"] == 1 + math.ceil(steps / 8)
