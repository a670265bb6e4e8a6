"""Closed-loop evaluation on the real simulator with the tiny host: records, errors, resumption."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from geocond.evaluate.rollout import EpisodeSpec, PolicyRunner, checkpoint_sha256, evaluate_cell
from geocond.model.backbone import load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import LoadedPolicy
from geocond.model.modeling_geocond import GeocondPolicy
from geocond.model.tokenizer import load_tokenizer
from geocond.model.vision import VisionEncoder
from geocond.policies import get_policy
from geocond.sim.configuration import SimConfig
from geocond.sim.env import LiberoTaskEnv

pytestmark = pytest.mark.sim
torch.set_num_threads(1)
MAX_STEPS = 3


@pytest.fixture(scope="module")
def env():
    with LiberoTaskEnv(0, SimConfig(camera_size=32, max_steps=MAX_STEPS)) as e:
        yield e


def runner(condition="f0", break_head=False):
    backbone = load_backbone(BackboneConfig(source="tiny"))
    policy = GeocondPolicy(GeocondConfig(condition=condition), backbone)
    if break_head:
        with torch.no_grad():
            policy.head.fc1.weight.fill_(float("nan"))
    loaded = LoadedPolicy(get_policy(condition), policy, load_tokenizer(backbone), backbone)
    return PolicyRunner(loaded, VisionEncoder(backbone))


def cell(env, run, specs, provenance, out, log=lambda s: None):
    return [r.to_json() for r in evaluate_cell(env, run, specs, provenance, out, log=log)]


def test_a_failing_episode_is_recorded_with_its_error_and_the_cell_goes_on(env, tmp_path):
    out = tmp_path / "cell.jsonl"
    specs = [EpisodeSpec("main", episode=e, seed=0) for e in (3, 7)]
    logs = []
    records = cell(env, runner(break_head=True), specs, {"condition": "f0", "task": 0}, out, log=logs.append)
    assert len(records) == 2 and out.is_file()
    for rec in records:
        assert rec["success"] is False and "non-finite action" in rec["error"]
        assert rec["steps"] == 0 and rec["episode"] in (3, 7)
    assert "2 episode errors" in logs[-1]
    assert [json.loads(line)["episode"] for line in out.read_text().splitlines()] == [3, 7]


def test_executed_action_is_clipped_with_the_gripper_as_its_sign():
    from geocond.actions import executed_action

    np.testing.assert_array_equal(executed_action([3, -2, 0.5, 0, 0, -1.5, 0.3]), [1, -1, 0.5, 0, 0, -1, 1])
    assert executed_action([0, 0, 0, 0, 0, 0, -0.01])[6] == -1 and executed_action(np.zeros(7))[6] == 0


def test_the_policy_is_told_the_actions_the_simulator_executed_not_its_raw_predictions(env):
    from geocond.evaluate.rollout import run_episode

    run = runner()
    with torch.no_grad():  # every predicted entry 3.0: out of range, gripper not exactly 1
        run.policy.head.fc2.weight.zero_()
        run.policy.head.fc2.bias.fill_(3.0)
    outcome = run_episode(env, run, EpisodeSpec("main", episode=3, seed=0))
    assert outcome["error"] is None and outcome["steps"] == MAX_STEPS
    np.testing.assert_array_equal(run.history.executed, np.ones((MAX_STEPS, 7)))


def test_records_carry_the_contract_fields_and_knockout_modes(env, tmp_path):
    specs = [EpisodeSpec("knockout", episode=3, seed=0, variant=m) for m in ("zero", "shuffle")]
    records = cell(env, runner(), specs, {"condition": "f0", "task": 0}, tmp_path / "ko.jsonl")
    for rec, mode in zip(records, ("zero", "shuffle")):
        assert rec["error"] is None, rec.get("traceback")
        assert rec["knockout"] == mode and rec["steps"] == MAX_STEPS
        for field in ("experiment", "condition", "seed", "task", "episode", "success", "reach", "grasp",
                      "transport", "place", "min_ee_obj_dist", "wall_s"):
            assert field in rec
        assert 0.0 < rec["min_ee_obj_dist"] < 1.0


def test_rollouts_are_deterministic_for_a_task_state_and_seed(env, tmp_path):
    r = runner("c2")
    a = cell(env, r, [EpisodeSpec("main", 5, 1)], {"condition": "c2", "task": 0}, tmp_path / "a.jsonl")
    b = cell(env, r, [EpisodeSpec("main", 5, 1)], {"condition": "c2", "task": 0}, tmp_path / "b.jsonl")
    assert a[0]["min_ee_obj_dist"] == b[0]["min_ee_obj_dist"]


def stored_sim_settings(cfg) -> dict:
    """A SimConfig as a record's eval_settings.sim holds it (JSON: tuples are lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def partial_record(env, **over) -> dict:
    rec = {"condition": "c0", "task": 0, "checkpoint_sha256": "abc",
           "eval_settings": {"sim": stored_sim_settings(env.cfg)}, "experiment": "main", "seed": 0, "episode": 3,
           "steps": 1, "error": None, "success": True, "reach": True, "grasp": True, "transport": True,
           "place": True, "min_ee_obj_dist": 0.01, "wall_s": 123.0}
    return {**rec, **over}


def write_partial(out, records: list[dict]) -> None:
    """Partial records as a killed evaluation leaves them, each with its trajectory chunk."""
    from geocond.evaluate.partial import CellOutput
    from geocond.evaluate.trajectory_files import Trajectory
    from geocond.records import parse_record

    with CellOutput(out, lambda s: None) as partial:
        for rec in records:
            steps = rec["steps"]
            partial.append(parse_record(rec, "test"), Trajectory(np.zeros((steps, 7), np.float32),
                                                                 np.zeros((steps + 1, 21), np.float32),
                                                                 np.zeros((steps + 1, 2), np.float32)))


def test_a_killed_cell_continues_from_the_partial_records_made_with_the_same_settings(env, tmp_path):
    out = tmp_path / "cell.jsonl"
    key = {"condition": "c0", "task": 0, "checkpoint_sha256": "abc"}
    done = partial_record(env)
    stale = partial_record(env, episode=7, checkpoint_sha256="another checkpoint")
    longer = partial_record(env, episode=5, steps=30,
                            eval_settings={"sim": stored_sim_settings(dataclasses.replace(env.cfg, max_steps=30))})
    write_partial(out, [done, stale, longer])
    specs = [EpisodeSpec("main", episode=e, seed=0) for e in (3, 7, 5)]
    logs = []
    records = cell(env, runner("c0"), specs, key, out, log=logs.append)
    assert records[0] == done  # kept, not rerun
    assert records[1]["wall_s"] != 123.0 and records[1]["checkpoint_sha256"] == "abc"  # stale one rerun
    assert records[2]["wall_s"] != 123.0 and records[2]["steps"] <= MAX_STEPS  # another horizon: rerun
    assert records[2]["eval_settings"]["sim"]["max_steps"] == MAX_STEPS
    assert any("reused 1 of 3 records" in line for line in logs)
    assert any("discarded 2 records made with other settings" in line and "eval_settings.sim.max_steps: 30" in line
               for line in logs)
    assert not out.with_name("cell.jsonl.partial").exists()
    assert not out.with_name("cell.jsonl.partial.traj").exists() and out.with_name("cell.traj.npz").is_file()


def test_a_cell_resumes_past_a_last_partial_line_cut_off_by_a_kill(env, tmp_path):
    out = tmp_path / "cell.jsonl"
    done = partial_record(env)
    cut = json.dumps(partial_record(env, episode=7))[:60]
    write_partial(out, [done])
    with open(out.with_name("cell.jsonl.partial"), "a") as fh:
        fh.write(cut)
    logs = []
    records = cell(env, runner("c0"), [EpisodeSpec("main", episode=3, seed=0)],
                   {"condition": "c0", "task": 0, "checkpoint_sha256": "abc"}, out, log=logs.append)
    assert records == [done]
    assert any("dropped an incomplete last line" in line for line in logs)


def test_checkpoint_hash_changes_with_the_weights(tmp_path):
    backbone = load_backbone(BackboneConfig(source="tiny"))
    policy = GeocondPolicy(GeocondConfig(condition="c0"), backbone)
    policy.save_pretrained(tmp_path / "a", policy="c0")
    h = checkpoint_sha256(tmp_path / "a")
    assert h == checkpoint_sha256(tmp_path / "a")
    with torch.no_grad():
        policy.head.fc1.bias.add_(1.0)
    policy.save_pretrained(tmp_path / "b", policy="c0")
    assert checkpoint_sha256(tmp_path / "b") != h


def test_a_blocked_displacement_is_a_failure_with_its_reason_and_a_distance(tmp_path):
    # Task 4 at 10 cm: every direction pushes the bowl into the cabinet (see geocond.sim.displace).
    with LiberoTaskEnv(4, SimConfig(camera_size=32, max_steps=MAX_STEPS)) as env4:
        records = cell(env4, runner("c0"), [EpisodeSpec("layout", episode=0, seed=0, variant=10.0)],
                       {"condition": "c0", "task": 4}, tmp_path / "layout.jsonl")
    rec = records[0]
    assert rec["success"] is False and "invalid" in rec["error"]
    assert rec["displacement"]["valid"] is False and rec["shift_cm"] == 10.0
    assert np.isfinite(rec["min_ee_obj_dist"])


def test_a_policy_is_not_evaluated_on_images_rendered_otherwise_than_its_training_images(tmp_path):
    from geocond.errors import InputError
    from geocond.model.factory import save_policy
    from geocond.settings import RunSettings

    backbone = load_backbone(BackboneConfig(source="tiny"))
    trained = LoadedPolicy(get_policy("c0"), GeocondPolicy(GeocondConfig(condition="c0"), backbone),
                           load_tokenizer(backbone), backbone,
                           rendering=SimConfig(camera_size=32).rendering())
    save_policy(trained, tmp_path / "policy")
    (tmp_path / "manifest.json").write_text(json.dumps(
        {"version": 1, "files": [], "tasks": {"0": {"heldout_init_states": [3], "train_init_states": [0]}}}))
    from geocond.evaluate.rollout import ExperimentRun, evaluate_saved_policy

    settings = RunSettings({"backbone": {"source": "tiny"}, "sim": {"camera_size": 32, "multisample": True}})
    with pytest.raises(InputError, match=r"sim.multisample: False in training vs True here"):
        evaluate_saved_policy([ExperimentRun("main", outs=(tmp_path / "cell.jsonl",))], tmp_path / "policy",
                              tmp_path / "manifest.json", [0], 0, settings, torch.device("cpu"))
    saved = json.loads((tmp_path / "policy" / "config.json").read_text())
    (tmp_path / "policy" / "config.json").write_text(json.dumps({**saved, "rendering": None}))
    with pytest.raises(InputError, match="config.json: field 'rendering' is null"):
        evaluate_saved_policy([ExperimentRun("main", outs=(tmp_path / "cell.jsonl",))], tmp_path / "policy",
                              tmp_path / "manifest.json", [0], 0, settings, torch.device("cpu"))
