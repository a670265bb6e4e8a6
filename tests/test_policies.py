"""The frame diagnostic's state-only policies (Sec. 3.3) as ordinary policies: their inputs, their
invariance under frame relabeling, persistence, and a tiny train -> rollout -> record run on the
real simulator through the same commands as the study's conditions."""

import json

import numpy as np
import pytest
import torch

from fixtures.policies import randomize_weights
from geocond.actions import ACTION_FRAMES
from geocond.data.cache import EpisodeFeatures
from geocond.errors import InputError
from geocond.evaluate.rollout import PolicyRunner
from geocond.geometry import PROPRIO, QuatSigns, axisangle_to_quat, mat_to_quat, quat_mul, rot_z
from geocond.inputs import INPUTS, training_episodes
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.factory import create_policy, load_policy, save_policy
from geocond.policies import POLICIES, STATE_POLICIES, get_policy
from geocond.sim.env import Observation
from geocond.sim.frame import FrameRelabel

torch.set_num_threads(1)
TINY = BackboneConfig("tiny")
HOME = np.array([1.0, 0.0, 0.0, 0.0])  # LIBERO's gripper-down EE orientation (xyzw)


def _obs(rng, ee_quat=None, t=0) -> Observation:
    ee_pos = np.array([-0.2, 0.0, 1.1]) + rng.normal(0, 0.05, 3)
    if ee_quat is None:
        ee_quat = quat_mul(axisangle_to_quat(rng.normal(0, 0.1, 3)), HOME)
    grip = np.array([0.03, -0.03]) + rng.normal(0, 0.003, 2)
    yaw = rng.uniform(-np.pi, np.pi, 2)
    return Observation(
        images={}, proprio=PROPRIO.make(ee_pos, ee_quat, grip), ee_pos=ee_pos, ee_quat=np.asarray(ee_quat),
        obj_pos=np.array([0.0, 0.1, 0.9]) + rng.normal(0, 0.05, 3),
        obj_quat=mat_to_quat(rot_z(yaw[0])), goal_pos=np.array([0.05, -0.15, 0.9]) + rng.normal(0, 0.05, 3),
        goal_quat=mat_to_quat(rot_z(yaw[1])), gripper_qpos=grip, success=False, t=t,
    )




def _build(name, seed=0, **values):
    return create_policy(get_policy(name), TINY, seed, {"chunk": 2, "open_loop_steps": 1, **values}, {})


def test_registry_holds_the_conditions_and_the_three_state_policies():
    assert set(STATE_POLICIES) == {"state-abs", "state-rel", "state-abs-mlp"}
    assert (INPUTS["absolute"].width, INPUTS["relative"].width) == (22, 16)
    assert POLICIES["state-rel"].action_frame == "ee" and POLICIES["f0"].inputs == "scene"
    with pytest.raises(InputError, match="unknown policy"):
        get_policy("state-foo")


def test_state_rel_inputs_and_world_actions_are_invariant_under_relabeling():
    rng = np.random.default_rng(0)
    kind = INPUTS["relative"]
    policy = randomize_weights(_build("state-rel"))
    observations = [_obs(rng, t=t) for t in range(4)]
    for angle in (45.0, 90.0, 137.0):
        relabel = FrameRelabel(angle, pivot=(0.1, -0.2, 0.0))
        a_run, b_run = PolicyRunner(policy), PolicyRunner(policy)
        a_run.start("pick up the black bowl")
        b_run.start("pick up the black bowl")
        for obs in observations:
            seen = relabel.observation(obs)
            np.testing.assert_allclose(
                kind.state_vector(seen.poses()[None], seen.proprio[None, PROPRIO.gripper]),
                kind.state_vector(obs.poses()[None], obs.proprio[None, PROPRIO.gripper]), atol=1e-9)
            a = a_run.act(obs)
            b = b_run.act(seen)  # the action in the relabeled frame
            np.testing.assert_allclose(relabel.action_to_world(b), a, atol=1e-5)
            assert np.abs(a[:6]).max() > 1e-3  # not trivially zero
            a_run.executed(a)  # each told it executed its own action, in its own frame
            b_run.executed(b)
    # Negative control: the absolute-state host's actions are not related by the relabeling.
    absolute = randomize_weights(_build("state-abs"))
    relabel = FrameRelabel(45.0)
    a_run, b_run = PolicyRunner(absolute), PolicyRunner(absolute)
    a_run.start("pick up the black bowl")
    b_run.start("pick up the black bowl")
    a, b = a_run.act(observations[0]), b_run.act(relabel.observation(observations[0]))
    assert np.abs(relabel.action_to_world(b) - a).max() > 1e-3


def test_state_abs_inputs_change_under_relabeling_and_ignore_quaternion_signs():
    rng = np.random.default_rng(1)
    spec = INPUTS["absolute"]
    obs = _obs(rng)
    grip = obs.proprio[None, PROPRIO.gripper]
    base = spec.state_vector(obs.poses()[None], grip)
    assert base.shape == (1, 22)
    np.testing.assert_allclose(base[0, :8], obs.proprio, atol=1e-6)  # the env's proprio (x > 0 EE quat)
    seen = FrameRelabel(45.0).observation(obs)
    assert np.abs(spec.state_vector(seen.poses()[None], grip) - base).max() > 0.05
    # q and -q are one rotation: the state does not depend on the sign the poses carry.
    flipped = obs.poses().copy()
    flipped[3:7] *= -1
    flipped[10:14] *= -1
    np.testing.assert_allclose(spec.state_vector(flipped[None], grip), base, atol=1e-12)
    # Through w = 0 (a half-turn about a horizontal axis) the EE axis-angle stays continuous.
    quats = [quat_mul(axisangle_to_quat([0, 0, s]), HOME) for s in (-0.02, -0.01, 0.0, 0.01, 0.02)]
    poses = np.stack([np.r_[obs.ee_pos, q, obs.poses()[7:]] for q in quats])
    poses[1::2, 3:7] *= -1  # alternating signs, as a hemisphere rule would produce
    aa = spec.state_vector(poses, np.repeat(grip, len(poses), 0))[:, 3:6]
    assert np.abs(np.diff(aa, axis=0)).max() < 0.05


def test_sign_memory_is_per_episode():
    signs = QuatSigns()
    p = np.zeros((1, 21))
    p[0, 3:7] = [-1.0, 0, 0, 0]
    p[0, 13] = p[0, 20] = 1.0
    assert signs.apply(p)[0, 3] == 1.0
    signs.reset()
    assert signs.apply(p)[0, 3] == 1.0


def test_training_episodes_use_the_policys_inputs_and_action_frame():
    rng = np.random.default_rng(2)
    obs = [_obs(rng, t=t) for t in range(6)]
    actions = rng.uniform(-1, 1, (6, 7))
    ep = EpisodeFeatures.from_observations(obs, actions, "pick up the black bowl", task_id=0, demo_id=3)
    rel = training_episodes(get_policy("state-rel"), [ep])[0]
    absolute = training_episodes(get_policy("state-abs"), [ep])[0]
    assert rel.vision.shape == (6, 0) and rel.proprio.shape == (6, 16) and absolute.proprio.shape == (6, 22)
    assert rel.episode_id == "task0/demo_3" and rel.features == {}
    np.testing.assert_allclose(absolute.actions, actions, atol=1e-6)
    quats = np.stack([o.ee_quat for o in obs])
    np.testing.assert_allclose(ACTION_FRAMES["ee"].to_observed(rel.actions, quats), actions, atol=1e-5)
    with pytest.raises(InputError, match="vision features"):
        training_episodes(get_policy("c0"), [ep])  # a condition's policy needs the cameras


def test_mlp_saves_and_loads_with_identical_actions(tmp_path):
    rng = np.random.default_rng(3)
    policy = randomize_weights(_build("state-abs-mlp", seed=4, chunk=3, hidden=32))
    assert policy.model.config.condition == "c0" and policy.model.config.chunk == 3
    observations = [_obs(rng, t=t) for t in range(3)]

    def actions(p):
        run = PolicyRunner(p)
        run.start("pick up the black bowl")
        out = []
        for obs in observations:
            out.append(run.act(obs))
            run.executed(out[-1])
        return np.stack(out)

    from geocond.train.configuration import TrainConfig
    from geocond.train.loop import train_policy

    ep = EpisodeFeatures.from_observations(observations, rng.uniform(-1, 1, (3, 7)), "pick up the black bowl")
    cfg = TrainConfig(steps=2, batch_size=1, warmup_steps=1, log_every=1, checkpoint_every=2)
    result = train_policy(policy.model, training_episodes(policy.spec, [ep]), policy.tokenizer, cfg, 0,
                          tmp_path / "run", log=lambda s: None)
    assert result.summary["steps"] == 2
    before = actions(policy)
    save_policy(policy, tmp_path / "policy")
    loaded = load_policy(tmp_path / "policy", TINY)
    assert type(loaded.model) is type(policy.model) and loaded.spec.name == "state-abs-mlp"
    np.testing.assert_array_equal(actions(loaded), before)
    with pytest.raises(InputError, match="config.json: missing"):
        load_policy(tmp_path, TINY)


# ---------------------------------------------------------------------------------------------
# The real simulator: expert demo -> cache -> geocond train -> geocond evaluate --experiment frame -> a record
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained_state_rel(tmp_path_factory):
    """A state-rel policy trained 4 steps through ``geocond train`` on two scripted demos of task 0."""
    from geocond.cli import main
    from geocond.data.cache import write_cache
    from geocond.data.expert import rollout_to_demo, run_expert
    from geocond.data.hdf5 import write_demos
    from geocond.hashing import sha256_file
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    tmp_path = tmp_path_factory.mktemp("state-rel")
    demos_file = tmp_path / "demos.hdf5"  # as LIBERO's official files: the scenes come from model_file
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=30)) as env:
        episodes, demos = [], []
        for init in (0, 1):
            r = run_expert(env, init, seed=0, max_steps=25)
            episodes.append(EpisodeFeatures.from_observations(r.observations, r.actions, env.instruction, 0, init))
            demos.append(rollout_to_demo(env, r, init, 0))
        write_demos(demos_file, demos, task_id=0, instruction=env.instruction, problem_name=env.problem_name,
                    bddl_file_name=env.bddl_file, layout="official")
    cache = tmp_path / "cache_task0.h5"
    write_cache(cache, episodes, task=0, instruction=episodes[0].instruction, demos_file=demos_file,
                demos_sha256=sha256_file(demos_file))
    manifest = tmp_path / "manifest.json"
    files = [{"path": str(demos_file), "sha256": sha256_file(demos_file)}]
    manifest.write_text(json.dumps({"version": 1, "files": files, "tasks": {"0": {
        "file": str(demos_file), "instruction": episodes[0].instruction, "train_demos": [0, 1],
        "train_init_states": [None, None], "heldout_init_states": [5], "n_init_states": 50}}}))
    train = {"steps": 4, "batch_size": 2, "lr": 1e-3, "warmup_steps": 1, "log_every": 2, "checkpoint_every": 2}
    out = tmp_path / "state-rel"
    settings = json.dumps({"backbone": {"source": "tiny"}, "train": train, "policy": {"chunk": 4}})
    assert main(["train", "--policy", "state-rel", "--manifest", str(manifest), "--cache", str(cache),
                 "--seed", "1", "--settings", settings, "--device", "cpu", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policy"] == "state-rel" and summary["steps"] == 4 and summary["episodes"] == 2
    assert (out / "curve.tsv").read_text().startswith("step\tl1\n")
    saved = json.loads((out / "policy" / "config.json").read_text())
    assert (saved["type"], saved["policy"], saved["rendering"]) == ("geocond", "state-rel", None)
    assert saved["backbone"]["source"] == "tiny" and saved["config"]["seed"] == 1
    return {"policy": out / "policy", "manifest": manifest, "demos": demos, "demos_file": demos_file, "cache": cache}


@pytest.mark.sim
def test_state_policy_trains_and_evaluates_through_the_study_commands(trained_state_rel, tmp_path):
    from geocond.cli import main
    from geocond.evaluate.trajectory_files import read_trajectories, trajectory_path
    from geocond.records import parse_record

    policy, manifest = trained_state_rel["policy"], trained_state_rel["manifest"]
    demos, demos_file = trained_state_rel["demos"], trained_state_rel["demos_file"]
    records_path = tmp_path / "frame.jsonl"
    eval_settings = json.dumps({"backbone": {"source": "tiny"}, "sim": {"max_steps": 20}})
    assert main(["evaluate", "--experiment", "frame", "--policy", str(policy), "--manifest", str(manifest),
                 "--task", "0", "--seed", "1", "--variants", "45", "--episodes", "1",
                 "--settings", eval_settings, "--out", str(records_path)]) == 0
    lines = records_path.read_text().splitlines()
    assert len(lines) == 1
    rec = json.loads(lines[0])
    assert rec["error"] is None, rec.get("traceback")
    assert (rec["experiment"], rec["condition"], rec["seed"], rec["task"], rec["episode"], rec["angle_deg"]) == \
        ("frame", "state-rel", 1, 0, 0, 45)
    assert rec["init_states_from"] == "train_demos" and 1 <= rec["steps"] <= 20
    assert rec["start_state"]["demos_file"] == str(demos_file) and rec["start_state"]["init_state_id"] is None
    # The rollout started at demo_0's first frame (its scene rebuilt from its model_file).
    (traj,) = read_trajectories(trajectory_path(records_path)).values()
    np.testing.assert_allclose(traj.poses[0], demos[0].poses[0], rtol=0, atol=1e-6)
    assert rec["eval_settings"]["sim"]["max_steps"] == 20 and rec["eval_settings"]["sim"]["cameras"] == []
    assert rec["eval_settings"]["backbone"]["source"] == "tiny"
    parsed = parse_record(rec, "frame.jsonl:1")
    assert parsed.level == 45 and parsed.min_ee_obj_dist > 0

    # A state policy has no gate to knock out (refused before any rollout); unknown settings keys are named.
    assert main(["evaluate", "--experiment", "knockout", "--policy", str(policy), "--manifest", str(manifest),
                 "--task", "0", "--seed", "1", "--variants", "zero", "--settings", eval_settings,
                 "--out", str(tmp_path / "ko.jsonl")]) == 2
    assert not (tmp_path / "ko.jsonl").exists()
    assert main(["train", "--policy", "state-rel", "--manifest", str(manifest), "--cache",
                 str(trained_state_rel["cache"]), "--seed", "1",
                 "--settings", json.dumps({"train": {"stepz": 1}}), "--out", str(tmp_path / "x")]) == 2


def _without_wall_time(path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k != "wall_s"} for line in path.read_text().splitlines()]


@pytest.mark.sim
def test_fit_cells_rolled_out_in_the_main_jobs_simulators_are_those_of_a_job_of_their_own(trained_state_rel, tmp_path):
    """The workflow's main job rolls out the fit check after each task's held-out episodes, on the
    same simulator and host: its fit records and trajectories are a fit-only job's, episode for episode."""
    from geocond.cli import main
    from geocond.evaluate.trajectory_files import read_trajectories, trajectory_path

    common = ["--policy", str(trained_state_rel["policy"]), "--manifest", str(trained_state_rel["manifest"]),
              "--task", "0", "--seed", "1", "--settings", json.dumps({"backbone": {"source": "tiny"},
                                                                      "sim": {"max_steps": 20}})]
    shared = [tmp_path / "shared" / "main.jsonl", tmp_path / "shared" / "fit.jsonl"]
    assert main(["evaluate", "--experiment", "main", "fit", *common, "--episodes", "all", "2",
                 "--out", *map(str, shared)]) == 0
    alone = tmp_path / "alone" / "fit.jsonl"
    assert main(["evaluate", "--experiment", "fit", *common, "--episodes", "2", "--out", str(alone)]) == 0
    assert [r["experiment"] for r in _without_wall_time(shared[0])] == ["main"]
    assert len(_without_wall_time(alone)) == 2 and _without_wall_time(shared[1]) == _without_wall_time(alone)
    together, apart = read_trajectories(trajectory_path(shared[1])), read_trajectories(trajectory_path(alone))
    assert together.keys() == apart.keys()
    for key in apart:
        np.testing.assert_array_equal(together[key].poses, apart[key].poses)
        np.testing.assert_array_equal(together[key].actions, apart[key].actions)


def _without_wall_time_bytes(path) -> list[str]:
    """Each record line as written, with only its wall time cut out."""
    import re

    lines = path.read_text().splitlines()
    assert all(line.count('"wall_s": ') == 1 for line in lines), lines
    return [re.sub(r'"wall_s": [0-9.e+-]+', '"wall_s": null', line) for line in lines]


@pytest.mark.sim
def test_a_cell_rolled_out_alone_is_the_cell_of_a_job_over_every_task_of_its_policy(trained_state_rel, tmp_path):
    """The workflow rolls out one cell per job: a cell's records (every byte but the wall time) and
    trajectories are those of the cell in one job over several tasks of the same policy, whichever
    task comes first (episodes are seeded by the policy's seed and their own initial state)."""
    from geocond.cli import main
    from geocond.evaluate.trajectory_files import read_trajectories, trajectory_path

    manifest = json.loads(trained_state_rel["manifest"].read_text())
    manifest["tasks"]["4"] = {**manifest["tasks"]["0"], "heldout_init_states": [2, 7]}  # held-out states only
    manifest_path = tmp_path / "manifest.json"
    manifest_path.write_text(json.dumps(manifest))
    common = ["--experiment", "main", "--policy", str(trained_state_rel["policy"]), "--manifest", str(manifest_path),
              "--seed", "1", "--settings", json.dumps({"backbone": {"source": "tiny"}, "sim": {"max_steps": 12}})]
    together = [tmp_path / "policy" / "task4.jsonl", tmp_path / "policy" / "task0.jsonl"]
    assert main(["evaluate", *common, "--task", "4", "0", "--out", *map(str, together)]) == 0
    for task, shared in zip((4, 0), together):
        alone = tmp_path / "cells" / f"task{task}.jsonl"
        assert main(["evaluate", *common, "--task", str(task), "--out", str(alone)]) == 0
        records = _without_wall_time_bytes(alone)
        n_states = len(manifest["tasks"][str(task)]["heldout_init_states"])
        assert len(records) == n_states and _without_wall_time_bytes(shared) == records
        assert [json.loads(r)["task"] for r in records] == [task] * n_states
        a, b = read_trajectories(trajectory_path(alone)), read_trajectories(trajectory_path(shared))
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key].poses, b[key].poses)
            np.testing.assert_array_equal(a[key].actions, b[key].actions)


@pytest.mark.parametrize("steps", [1, 7])
def test_rollout_feeds_the_policy_the_same_action_history_as_training(steps):
    """The runner's previous-action input is previous_actions() of the executed actions, each in the
    policy's frame (state-rel acts in the EE frame) converted with the orientation it was chosen at."""
    from geocond.actions import previous_actions

    rng = np.random.default_rng(5)
    loaded = randomize_weights(_build("state-rel", prev_action_steps=steps))
    seen_inputs = []
    step = loaded.model.step
    loaded.model.step = lambda state, inputs: seen_inputs.append(inputs.prev_action[0, 0].numpy()) or step(state, inputs)
    run = PolicyRunner(loaded)
    run.start("pick up the black bowl")
    observations = [_obs(rng, t=t) for t in range(9)]
    executed_policy_frame = []
    for obs in observations:
        action = run.act(obs)
        executed = np.clip(action + rng.normal(0, 0.1, 7), -1, 1)  # what the simulator did differs
        run.executed(executed)
        executed_policy_frame.append(ACTION_FRAMES["ee"].to_policy(executed, obs.ee_quat))
    expected = previous_actions(np.array(executed_policy_frame), steps)
    np.testing.assert_allclose(np.array(seen_inputs), expected, atol=1e-6)


def test_every_registered_policy_is_of_a_registered_type_whose_configuration_it_builds():
    from geocond.model.policy_types import POLICY_TYPES
    from geocond.model.saved_policy import policy_config

    assert {spec.type for spec in POLICIES.values()} == set(POLICY_TYPES)
    for spec in POLICIES.values():
        assert type(policy_config(spec, 0, {}, {})) is POLICY_TYPES[spec.type].config_class
        assert POLICY_TYPES[spec.type].model_class().config_class is POLICY_TYPES[spec.type].config_class
