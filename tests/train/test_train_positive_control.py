"""Training and rollouts see the same inputs: along a real demonstration replayed in the simulator
(its own actions executed step by step), every input the rollout runner builds for the policy
equals, bit for bit, the input the trainer builds for that step from the frame cache, and the
streamed action chunk equals the full-sequence forward. Any disagreement on actions (frames, the
executed action fed back, the previous-action history), features (at the policy's frames: with a
query every 8 steps, the increments, time and gripper events since the previous query), images or
timing fails it.

The demonstration, cache and vision features go through the commands the workflow runs
(``geocond demos``, ``manifest make``, ``cache``, ``vision-features``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fixtures.policies import randomize_weights

pytestmark = pytest.mark.sim
torch.set_num_threads(1)

SIM = {"camera_size": 32, "max_steps": 200}


@pytest.fixture(scope="module")
def demonstration(tmp_path_factory):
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
    return demos, cache, vision


@pytest.mark.parametrize("name, prev_steps, open_loop", [("c2", 1, 1), ("f0", 7, 1), ("state-rel", 3, 1), ("f0", 8, 8)])
def test_rollout_inputs_equal_training_inputs_along_a_demonstration(demonstration, name, prev_steps, open_loop):
    from geocond.data.cache import load_cache
    from geocond.data.hdf5 import read_demos
    from geocond.evaluate.rollout import PolicyRunner
    from geocond.inputs import INPUTS, training_episodes
    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.factory import create_policy
    from geocond.model.vision import VisionEncoder, load_vision_features
    from geocond.policies import get_policy
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv
    from geocond.train.batching import EpisodeBatcher
    from geocond.train.configuration import TrainConfig

    demos, cache, vision = demonstration
    spec = get_policy(name)
    needs_vision = INPUTS[spec.inputs].needs_vision
    cached = load_cache(cache, images=False)
    episodes = training_episodes(spec, cached, load_vision_features(vision) if needs_vision else None,
                                 interval=open_loop)  # the features at the policy's frames, as `geocond train`
    widths = {"proprio_dim": int(episodes[0].proprio.shape[1]),
              "vision_dim": int(episodes[0].vision.shape[1]) // 2}
    values = {"prev_action_steps": prev_steps, "open_loop_steps": open_loop}
    loaded = randomize_weights(create_policy(spec, BackboneConfig("tiny"), 0, values, widths))
    batcher = EpisodeBatcher(episodes, spec.condition, loaded.model.config.chunk, loaded.tokenizer,
                             TrainConfig(batch_size=1, prev_action_noise_std=0.0), torch.Generator().manual_seed(0),
                             prev_action_steps=prev_steps, open_loop_steps=open_loop)
    trained_on = batcher.batch([0]).inputs  # the demonstration's phase-0 queries: the rollout's
    loaded.model.eval()
    with torch.no_grad():
        full = loaded.model(trained_on)[0]

    seen = []
    step = loaded.model.step
    loaded.model.step = lambda state, inputs: seen.append(inputs) or step(state, inputs)
    runner = PolicyRunner(loaded, VisionEncoder(loaded.backbone) if needs_vision else None)
    (demo,) = read_demos(demos, images=False)
    sim = SimConfig(**SIM) if needs_vision else SimConfig(**SIM, cameras=())
    with LiberoTaskEnv(0, sim) as env:
        obs = env.reset(demo.init_state_id, demo.seed)
        runner.start(env.instruction)
        ids, _ = loaded.tokenizer.encode([env.instruction])
        assert torch.equal(ids, trained_on.instruction_ids)
        for t, action in enumerate(demo.actions):
            runner.act(obs)
            assert len(seen) == t // open_loop + 1  # queried at frames 0, n, 2n, ... only
            online, token = seen[-1], t // open_loop
            for field in ("vision", "proprio", "prev_action"):
                assert torch.equal(getattr(online, field)[0, 0], getattr(trained_on, field)[0, token]), (field, t)
            for family, values in trained_on.features.items():
                assert torch.equal(online.features[family][0, 0], values[0, token]), (family, t)
            obs = env.step(action)
            runner.executed(action)
    assert len(seen) == trained_on.proprio.shape[1] == -(-len(demo.actions) // open_loop)
    assert len(demo.actions) > 80
    with torch.no_grad():  # the same inputs streamed one step at a time give the full forward's chunks
        state = loaded.model.start_episode(trained_on.instruction_ids, trained_on.instruction_mask)
        streamed = torch.stack([step(state, s)[None] for s in seen])[:, 0]
    assert (streamed - full).abs().max() <= 1e-4


# Converged on the one demonstration: plain L1 ~0.002. c0 reads the images, the proprioception
# and its executed previous actions, so this closed loop exercises frames, actions fed back and
# timing; the bit-exact test above covers the features. Behaviour cloning from one demonstration
# has no data off the demonstrated path, so small deviations compound: the previous-action noise
# is raised from the recipe's 0.05 to 0.1 so the policy leans less on its own last action (with
# 0.05, or with c2's geometry features, the closed loop has dropped the bowl ~4 cm short of the
# plate). With a query every 8 steps a demonstration is 8 sequences of an eighth of its frames, so
# a batch holds 8 of them: each step then fits as many targets as one every-step sequence gives
# (at batch 1 the run ends at L1 ~0.010, short of converged). Slow (about 2 minutes a case) and,
# being a chaotic closed loop, sensitive to float rounding across CPUs: run with `pytest -m slow`.
CONTROL_TRAIN = {"steps": 2000, "batch_size": 1, "lr": 0.003, "warmup_steps": 10, "log_every": 50,
                 "checkpoint_every": 2000, "prev_action_noise_std": 0.1}


@pytest.mark.slow
@pytest.mark.parametrize("open_loop_steps", [1, 8])  # a query every step; the whole chunk (every profile's)
def test_policy_trained_to_convergence_on_one_demonstration_reproduces_it_closed_loop(demonstration, tmp_path,
                                                                                    open_loop_steps):
    from geocond.cli import main
    from geocond.data.hdf5 import read_demos
    from geocond.evaluate.rollout import EpisodeSpec, PolicyRunner, run_episode
    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.factory import load_policy
    from geocond.model.vision import VisionEncoder
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    demos, cache, vision = demonstration
    manifest = cache.parent.parent / "manifest.json"
    run = tmp_path / "run"
    assert main(["train", "--policy", "c0", "--seed", "0", "--manifest", str(manifest), "--cache", str(cache),
                 "--vision", str(vision), "--settings", json.dumps({"backbone": {"source": "tiny"},
                                                                    "policy": {"open_loop_steps": open_loop_steps},
                                                                    "train": {**CONTROL_TRAIN,
                                                                              "batch_size": open_loop_steps}}),
                 "--device", "cpu", "--threads", "1", "--out", str(run)]) == 0
    assert json.loads((run / "summary.json").read_text())["final_l1"] < 0.01  # converged
    (demo,) = read_demos(demos, images=False)
    loaded = load_policy(run / "policy", BackboneConfig("tiny"))
    with LiberoTaskEnv(0, SimConfig(**SIM)) as env:
        out = run_episode(env, PolicyRunner(loaded, VisionEncoder(loaded.backbone)),
                          EpisodeSpec("main", episode=demo.init_state_id, seed=demo.seed))
    ee = out["trajectory"].poses[:, :3].astype(np.float64)
    n = min(len(ee), len(demo.poses))
    deviation = np.linalg.norm(ee[:n] - demo.poses[:n, :3], axis=1)
    profile = " ".join(f"{t}:{100 * deviation[t]:.1f}cm" for t in range(0, n, 10))
    assert out["error"] is None and out["success"], f"{out['steps']} steps; EE off the demo's path: {profile}"
    # Up to the grasp it follows the demonstration closely (the end effector within 1 cm).
    grasp = int(np.argmax(demo.actions[:, 6] > 0))
    assert deviation[:grasp].max() < 0.01, profile
