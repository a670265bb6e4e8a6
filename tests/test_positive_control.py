"""Positive control: a policy trained to convergence on one demonstration reproduces it closed loop
from the demonstration's own initial state. It fails whenever training and rollouts disagree on
actions (frames, the executed action fed back), features, images or timing.

The demonstration, cache, vision features and training go through the same commands the workflow
runs (``geocond demos``, ``manifest make``, ``cache``, ``vision-features``, ``train``); the rollout
is the evaluator's own episode loop."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim
torch.set_num_threads(1)

SIM = {"camera_size": 32, "max_steps": 200}
TRAIN = {"steps": 2000, "batch_size": 1, "lr": 0.001, "warmup_steps": 10, "log_every": 50,
         "checkpoint_every": 2000, "prev_action_noise_std": 0.0}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from geocond.cli import main

    work = tmp_path_factory.mktemp("control")
    demos, manifest = work / "demos" / "task0.hdf5", work / "manifest.json"
    cache, vision = work / "cache" / "task0.h5", work / "vision" / "task0.h5"
    assert main(["demos", "--task", "0", "--n", "1", "--out", str(demos), "--camera-size", "32"]) == 0
    assert main(["manifest", "make", "--demos", str(demos), "--n-train", "1", "--n-heldout", "1",
                 "--seed", "0", "--out", str(manifest)]) == 0
    assert main(["cache", "--manifest", str(manifest), "--task", "0", "--out", str(cache),
                 "--settings", json.dumps({"sim": SIM})]) == 0
    assert main(["vision-features", "--cache", str(cache), "--settings", '{"backbone": {"source": "tiny"}}',
                 "--out", str(vision)]) == 0
    settings = json.dumps({"backbone": {"source": "tiny"}, "train": TRAIN})
    assert main(["train", "--policy", "c2", "--seed", "0", "--manifest", str(manifest), "--cache", str(cache),
                 "--vision", str(vision), "--settings", settings, "--device", "cpu", "--out", str(work / "run")]) == 0
    return work, demos


def test_a_policy_fit_to_one_demonstration_reproduces_it_closed_loop(trained):
    from geocond.data.hdf5 import read_demos
    from geocond.evaluate.rollout import EpisodeSpec, PolicyRunner, run_episode
    from geocond.model.backbone import BackboneConfig
    from geocond.model.vision import VisionEncoder
    from geocond.policies import load_policy
    from geocond.sim.env import LiberoTaskEnv, SimConfig

    work, demos = trained
    summary = json.loads((work / "run" / "summary.json").read_text())
    assert summary["final_l1"] < 0.015, summary["final_l1"]  # converged on its one demonstration
    (demo,) = read_demos(demos, images=False)
    loaded = load_policy(work / "run" / "policy", BackboneConfig("tiny"))
    runner = PolicyRunner(loaded, VisionEncoder(loaded.backbone))
    with LiberoTaskEnv(0, SimConfig(**SIM)) as env:
        outcome = run_episode(env, runner, EpisodeSpec("main", episode=demo.init_state_id, seed=demo.seed))
    assert outcome["error"] is None
    assert outcome["success"], f"failed its own demonstration ({outcome['steps']} steps, stages {outcome})"
    assert outcome["steps"] <= len(demo.actions) + 20
    # the first steps, before any drift: the executed actions are the demonstration's
    first = min(20, len(demo.actions))
    np.testing.assert_allclose(runner.history.executed[:first], demo.actions[:first], atol=0.15)
