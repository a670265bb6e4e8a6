"""Trainer behaviour on the tiny host with synthetic demonstrations (no simulator)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from geocond.contracts import TrainingEpisode
from geocond.features import FEATURE_DIMS
from geocond.model.backbone import load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.modeling_geocond import GeocondPolicy
from geocond.model.tokenizer import load_tokenizer
from geocond.train.batching import EpisodeBatcher, chunk_targets, event_weights
from geocond.train.configuration import TrainConfig
from geocond.train.loop import l1_losses, train_policy, write_summary

torch.set_num_threads(1)


def synthetic_episodes(n=3, T=12, vision_width=64):
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(n):
        actions = rng.uniform(-1, 1, (T, 7)).astype(np.float32)
        actions[:, -1] = np.where(np.arange(T) < T // 2, -1.0, 1.0)
        valid = np.ones(T, dtype=bool)
        valid[0] = False
        episodes.append(TrainingEpisode(
            episode_id=f"ep{i}", task=i % 2, instruction=f"put the bowl {i} on the plate",
            actions=actions, proprio=rng.normal(size=(T, 8)).astype(np.float32),
            vision=rng.normal(size=(T, vision_width)).astype(np.float32),
            features={f: rng.normal(size=(T, d)).astype(np.float32) for f, d in FEATURE_DIMS.items()},
            valid=valid,
        ))
    return episodes


def make(condition, seed=0):
    backbone = load_backbone(BackboneConfig(source="tiny"))
    policy = GeocondPolicy(GeocondConfig(condition=condition, seed=seed, vision_dim=backbone.vision_dim), backbone)
    return policy, load_tokenizer(backbone)


CFG = dict(steps=6, batch_size=2, lr=1e-3, warmup_steps=1, log_every=2, checkpoint_every=2)


def trainable_state(policy):
    return {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}


def run(tmp_path, condition="f0", seed=0, stop_after=None, workdir="w", log=lambda s: None, policy_args=None,
        episodes=None, **train_args):
    backbone = load_backbone(BackboneConfig(source="tiny"))
    policy = GeocondPolicy(GeocondConfig(condition=condition, seed=seed, vision_dim=backbone.vision_dim,
                                         **(policy_args or {})), backbone)
    eps = episodes or synthetic_episodes(vision_width=2 * policy.config.vision_dim)
    result = train_policy(policy, eps, load_tokenizer(backbone), TrainConfig(**{**CFG, **train_args}), seed,
                          tmp_path / workdir, log=log, stop_after=stop_after)
    return policy, result


def test_chunk_targets_repeat_nothing_past_the_end_and_mask_it():
    actions = np.arange(5 * 7, dtype=np.float32).reshape(5, 7)
    targets, mask = chunk_targets(actions, 3)
    assert targets.shape == (5, 3, 7)
    np.testing.assert_array_equal(targets[1, 2], actions[3])
    assert mask[3].tolist() == [True, True, False] and mask[4].tolist() == [True, False, False]


def test_event_weights_peak_at_gripper_changes():
    actions = np.zeros((10, 7), dtype=np.float32)
    actions[:, -1] = -1
    actions[5:, -1] = 1
    w = event_weights(actions, weight=2.0, tau=3.0)
    assert w[5] == pytest.approx(3.0)
    assert w.argmax() == 5 and w[0] < w[3] < w[5]


def test_shuffled_condition_permutes_gate_features_only_over_valid_steps():
    policy, tok = make("f0-shuffled")
    eps = synthetic_episodes(vision_width=2 * policy.config.vision_dim)
    batcher = EpisodeBatcher(eps, "f0-shuffled", 8, tok, TrainConfig(**CFG), torch.Generator().manual_seed(0))
    shuffled, original = batcher.features_of(0, "g"), eps[0].features["g"]
    np.testing.assert_array_equal(shuffled[0], original[0])  # invalid step stays put
    assert not np.array_equal(shuffled[1:], original[1:])
    np.testing.assert_array_equal(np.sort(shuffled[1:], axis=0), np.sort(original[1:], axis=0))
    plain = EpisodeBatcher(eps, "f0", 8, tok, TrainConfig(**CFG), torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(plain.features_of(0, "g"), original)


@pytest.mark.parametrize("steps", [1, 7])
def test_batches_hold_the_last_n_executed_actions_noised_except_the_gripper(steps):
    from geocond.actions import NOOP_ACTION, previous_actions

    policy, tok = make("f0")
    eps = synthetic_episodes(vision_width=2 * policy.config.vision_dim)
    clean = EpisodeBatcher(eps, "f0", 8, tok, TrainConfig(**CFG, prev_action_noise_std=0.0),
                           torch.Generator().manual_seed(0), prev_action_steps=steps)
    noisy = EpisodeBatcher(eps, "f0", 8, tok, TrainConfig(**CFG), torch.Generator().manual_seed(0),
                           prev_action_steps=steps)
    prev, noised = clean.sample().inputs.prev_action, noisy.sample().inputs.prev_action
    assert prev.shape[-1] == 7 * steps
    # the first row of whichever episode was drawn first: all no-ops; its step 3: actions 3-steps .. 2
    first = torch.randint(len(eps), (CFG["batch_size"],), generator=torch.Generator().manual_seed(0))[0]
    expected = previous_actions(eps[first].actions, steps)
    np.testing.assert_allclose(prev[0, : len(expected)].numpy(), expected, rtol=0, atol=1e-7)
    np.testing.assert_allclose(prev[0, 0].numpy(), np.tile(NOOP_ACTION, steps), atol=0)
    np.testing.assert_array_equal(noised[..., 6::7], prev[..., 6::7])  # every gripper slot exact
    assert not torch.equal(noised, prev)


@pytest.mark.parametrize("steps", [1, 7])
def test_a_policy_with_n_previous_actions_trains(tmp_path, steps):
    _, result = run(tmp_path, policy_args={"prev_action_steps": steps})
    assert result.summary["steps"] == CFG["steps"] and np.isfinite(result.summary["final_l1"])


def test_training_changes_lora_and_the_own_modules_but_no_base_parameter(tmp_path):
    policy, tok = make("f0")
    base = {n: p.detach().clone() for n, p in policy.named_parameters() if not p.requires_grad}
    before = trainable_state(policy)
    assert len(base) > 20 and all("lora_" in n or n.split(".")[0] in policy.own_modules() for n in before)
    eps = synthetic_episodes(vision_width=2 * policy.config.vision_dim)
    train_policy(policy, eps, tok, TrainConfig(**CFG, weight_decay=0.1), 0, tmp_path / "w", log=lambda s: None)
    for n, p in policy.named_parameters():
        if not p.requires_grad:
            assert torch.equal(p, base[n]), n
    changed = [n for n, p in trainable_state(policy).items() if not torch.equal(p, before[n])]
    assert any("lora_B" in n for n in changed) and any(n.startswith("head.") for n in changed)
    assert any(n.startswith("gate.") for n in changed)


def test_same_seed_gives_the_same_weights_and_summary(tmp_path):
    a, ra = run(tmp_path, workdir="a")
    b, rb = run(tmp_path, workdir="b")
    for n, p in trainable_state(a).items():
        assert torch.equal(p, trainable_state(b)[n]), n
    strip = lambda s: {k: v for k, v in s.items() if k != "wall_s"}  # noqa: E731
    assert strip(ra.summary) == strip(rb.summary)
    c, _ = run(tmp_path, seed=1, workdir="c")
    assert any(not torch.equal(p, trainable_state(c)[n]) for n, p in trainable_state(a).items())


def test_killed_run_resumes_from_its_checkpoint_to_the_same_weights(tmp_path):
    full, full_result = run(tmp_path, workdir="full")
    _, partial = run(tmp_path, workdir="resumed", stop_after=4)
    assert partial.summary == {} and (tmp_path / "resumed" / "checkpoint.pt").is_file()
    resumed, resumed_result = run(tmp_path, workdir="resumed")
    for n, p in trainable_state(full).items():
        assert torch.equal(p, trainable_state(resumed)[n]), n
    assert resumed_result.curve == full_result.curve


@pytest.mark.parametrize("change", [
    {"lr": 1e-2},  # an override of one condition's settings
    {"steps": 2},  # fewer steps than the checkpoint had done
    {"policy_args": {"lora_rank": 4}},  # other trainable shapes
    {"episodes": "other"},  # other demonstrations
])
def test_checkpoint_of_a_run_with_other_settings_or_data_is_discarded_not_resumed(tmp_path, change):
    _, partial = run(tmp_path, workdir="w", stop_after=4)
    assert partial.summary == {} and (tmp_path / "w" / "checkpoint.pt").is_file()
    change = dict(change)
    if change.get("episodes") == "other":
        change["episodes"] = synthetic_episodes(n=2)
    messages = []
    changed, result = run(tmp_path, workdir="w", log=messages.append, **change)
    fresh, fresh_result = run(tmp_path, workdir="fresh", **change)
    assert any("made by another run" in m and m.endswith("; starting fresh") for m in messages), messages
    assert not any("resumed" in m for m in messages)
    assert result.summary["steps"] == fresh_result.summary["steps"] == change.get("steps", CFG["steps"])
    for n, p in trainable_state(fresh).items():
        assert torch.equal(p, trainable_state(changed)[n]), n


def test_discarded_checkpoint_log_names_the_setting_that_changed(tmp_path):
    run(tmp_path, workdir="w", stop_after=4)
    messages = []
    run(tmp_path, workdir="w", log=messages.append, lr=1e-2)
    assert any("train.lr: 0.001 -> 0.01" in m for m in messages), messages


def test_unreadable_checkpoint_is_replaced_by_a_fresh_run(tmp_path):
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "checkpoint.pt").write_bytes(b"cut off")
    messages = []
    _, result = run(tmp_path, workdir="w", log=messages.append)
    assert result.summary["steps"] == CFG["steps"]
    assert any("unreadable" in m for m in messages)


def test_checkpoint_every_that_is_not_a_multiple_of_log_every_is_rejected_at_once():
    from geocond.errors import InputError

    with pytest.raises(InputError, match="'checkpoint_every' \\(3\\) must be a multiple of 'log_every' \\(2\\)"):
        TrainConfig(**{**CFG, "checkpoint_every": 3})


def test_outputs_hold_policy_summary_and_curve(tmp_path):
    policy, result = run(tmp_path, condition="c1")
    policy.save_pretrained(tmp_path / "policy", policy="c1")
    write_summary(result, tmp_path / "summary.json", tmp_path / "curve.tsv")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["steps"] == 6 and summary["trainable_parameters"] == policy.trainable_parameters()
    assert summary["converged"] == (summary["final_l1"] <= summary["converged_max_l1"])
    lines = (tmp_path / "curve.tsv").read_text().splitlines()
    assert lines[0] == "step\tl1" and len(lines) == 1 + 3
    assert (tmp_path / "policy" / "lora" / "adapter_model.safetensors").is_file()


def test_saved_policy_folder_is_the_same_bytes_in_every_run(tmp_path):
    """peft keeps LoRA targets in a set; the saved config must not depend on Python's string hashing."""
    import subprocess
    import sys

    script = ("import sys, torch; torch.set_num_threads(1); from geocond.model.configuration_backbone import BackboneConfig; "
              "from geocond.model.configuration_geocond import GeocondConfig; "
              "from geocond.model.factory import build_policy; "
              "build_policy(GeocondConfig(condition='c0'), BackboneConfig('tiny')).save_pretrained(sys.argv[1], "
              "policy='c0')")
    for seed in ("1", "2"):
        subprocess.run([sys.executable, "-c", script, str(tmp_path / seed)], check=True,
                       env={**__import__("os").environ, "PYTHONHASHSEED": seed})
    from geocond.evaluate.rollout import checkpoint_sha256

    assert checkpoint_sha256(tmp_path / "1") == checkpoint_sha256(tmp_path / "2")


def test_device_auto_falls_back_to_cpu_and_unknown_devices_are_named():
    from geocond.errors import InputError
    from geocond.settings import resolve_device

    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(InputError, match="not a torch device"):
        resolve_device("tpu-ish")
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="CUDA is not available"):
            resolve_device("cuda")


# ---------------------------------------------------------------------------------------------
# The feature families are computed at the policy's interval (open_loop_steps), from the cache
# ---------------------------------------------------------------------------------------------
def cached_demo(T=30, demo_id=0):
    from geocond.data.cache import EpisodeFeatures

    rng = np.random.default_rng(demo_id)
    poses = np.zeros((T, 21))
    for o in (0, 7, 14):
        poses[:, o:o + 3] = np.cumsum(rng.normal(scale=0.01, size=(T, 3)), axis=0)
        q = rng.normal(size=(T, 4))
        poses[:, o + 3:o + 7] = q / np.linalg.norm(q, axis=1, keepdims=True)
    actions = rng.uniform(-1, 1, (T, 7))
    actions[:, 6] = np.where(np.arange(T) >= 2, 1.0, -1.0)  # the gripper closes at frame 3
    valid = np.ones(T, bool)
    valid[[6, 20]] = False
    return EpisodeFeatures(task_id=0, demo_id=demo_id, instruction="put the bowl on the plate", actions=actions,
                           proprio=rng.normal(size=(T, 8)).astype(np.float32), poses=poses, valid=valid)


@pytest.mark.parametrize("interval", [1, 8])
def test_training_episodes_compute_the_families_at_the_policys_interval_from_the_cache(interval):
    from geocond.features import compute_features, prev_gripper_commands
    from geocond.inputs import training_episodes
    from geocond.policies import get_policy

    ep = cached_demo()
    (episode,) = training_episodes(get_policy("f0"), [ep], {"demo_0": np.zeros((30, 4), np.float32)},
                                   interval=interval)
    expected = compute_features(ep.poses, prev_gripper_commands(ep.actions), ep.valid, interval=interval)
    assert set(episode.features) == set(FEATURE_DIMS)
    for fam, arr in expected.items():
        assert episode.features[fam].dtype == np.float32
        assert np.array_equal(episode.features[fam], arr.astype(np.float32)), fam
    # the token at 8 sees the gripper close at frame 3 only at the policy's interval
    assert episode.features["g"][8, 5] == (1.0 if interval == 8 else 0.0)


@pytest.mark.parametrize("policy, interval", [({"open_loop_steps": 8}, 8), ({"open_loop_steps": 1}, 1),
                                              ({"chunk": 4}, 4)])  # None: the chunk's
def test_training_a_policy_computes_its_features_at_its_open_loop_steps(monkeypatch, tmp_path, policy, interval):
    import geocond.train.run as run_module
    from geocond.features import compute_features, prev_gripper_commands
    from geocond.settings import RunSettings

    demos = [cached_demo(demo_id=k) for k in (0, 1)]
    seen = {}

    class Stop(Exception):
        pass

    def train_policy(model, episodes, *args, **kwargs):
        seen["episodes"], seen["open_loop_steps"] = episodes, model.config.open_loop_steps
        raise Stop

    monkeypatch.setattr(run_module, "verify_manifest", lambda path: None)
    monkeypatch.setattr(run_module, "load_cache", lambda path, images: demos)
    monkeypatch.setattr(run_module, "load_vision_features",
                        lambda path: {f"demo_{ep.demo_id}": np.zeros((len(ep), 4), np.float32) for ep in demos})
    monkeypatch.setattr(run_module, "cache_rendering", lambda path: {})
    monkeypatch.setattr(run_module, "sha256_file", lambda path: "0" * 64)
    monkeypatch.setattr(run_module, "check_training_files", lambda manifest, caches, visions: ["0" * 64] * len(caches))
    monkeypatch.setattr(run_module, "train_policy", train_policy)
    settings = RunSettings({"backbone": {"source": "tiny"}, "policy": policy})
    with pytest.raises(Stop):
        run_module.train_registered_policy("b1", 0, "manifest.json", ["cache.h5"], ["vision.h5"], settings, "cpu",
                                           tmp_path)
    assert seen["open_loop_steps"] == interval
    for ep, episode in zip(demos, seen["episodes"]):
        expected = compute_features(ep.poses, prev_gripper_commands(ep.actions), ep.valid, interval=interval)
        assert np.array_equal(episode.features["g"], expected["g"].astype(np.float32))
        assert np.array_equal(episode.features["clock"], expected["clock"].astype(np.float32))


def test_padding_every_batch_to_the_longest_sequence_leaves_the_loss_and_gradients_unchanged():
    policy, tokenizer = make("c2")
    policy.eval()  # no LoRA dropout: the same function twice
    cfg = TrainConfig(**CFG)
    episodes = [ep for T in (9, 12, 15) for ep in synthetic_episodes(n=1, T=T, vision_width=2 * policy.config.vision_dim)]
    losses, grads = [], []
    for pad in (False, True):
        batcher = EpisodeBatcher(episodes, "c2", policy.config.chunk, tokenizer, cfg,
                                 torch.Generator().manual_seed(0), pad_to_longest=pad)
        batch = batcher.batch([0, 1])  # 9 and 12 steps
        assert batch.targets.shape[1] == (15 if pad else 12)
        policy.zero_grad(set_to_none=True)
        objective, plain = l1_losses(policy(batch.inputs), batch)
        objective.backward()
        losses.append((float(objective), float(plain)))
        grads.append(torch.cat([p.grad.flatten() for p in policy.parameters() if p.requires_grad]))
    np.testing.assert_allclose(losses[0], losses[1], rtol=1e-5)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-4, atol=1e-6)


def test_a_compiled_run_is_one_graph_and_follows_the_eager_run(tmp_path):
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    _, eager = run(tmp_path, condition="c2", workdir="eager", steps=4, log_every=1, checkpoint_every=4)
    compiled_policy, compiled = run(tmp_path, condition="c2", workdir="compiled", steps=4, log_every=1,
                                    checkpoint_every=4, compile=True)
    assert not torch._dynamo.utils.counters["graph_break"]  # the whole forward in one graph
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] == 1
    np.testing.assert_allclose([l1 for _, l1 in compiled.curve], [l1 for _, l1 in eager.curve], rtol=1e-4)
    assert compiled.summary["train_config"]["compile"] is True
    assert all(torch.isfinite(p).all() for p in compiled_policy.parameters())
