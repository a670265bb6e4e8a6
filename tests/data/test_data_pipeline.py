"""geocond demos -> manifest -> cache on the real simulator (one short demo, tiny images)."""

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def test_demos_manifest_cache_pipeline(tmp_path, monkeypatch, capsys):
    from geocond.cli import main
    from geocond.data.cache import load_cache
    from geocond.data.hdf5 import read_demos, read_info
    from geocond.features import FEATURE_DIMS

    monkeypatch.chdir(tmp_path)
    assert main(["demos", "--task", "0", "--n", "1", "--out", "demos/task0.hdf5", "--camera-size", "16"]) == 0
    out = capsys.readouterr()
    assert out.out.strip().splitlines()[-1] == "success 1/1"
    assert "init state 0: success" in out.err
    info = read_info("demos/task0.hdf5")
    assert info.task_id == 0 and info.init_state_ids == {0: 0} and info.ours
    (demo,) = read_demos("demos/task0.hdf5")
    assert demo.images["agentview"].shape[1:] == (16, 16, 3) and demo.states.shape[1] == 92

    assert main(["manifest", "make", "--demos", "demos/task0.hdf5", "--n-train", "1", "--n-heldout", "10",
                 "--seed", "0", "--out", "manifest.json"]) == 0
    assert main(["manifest", "verify", "manifest.json"]) == 0
    assert main(["cache", "--demos", "demos/task0.hdf5", "--manifest", "manifest.json", "--task", "0",
                 "--out", "cache/task0.h5", "--settings", '{"sim": {"camera_size": 16}}']) == 0
    assert "demo_0 (1/1)" in capsys.readouterr().err
    from geocond.data.cache import cache_rendering
    from geocond.sim.configuration import SimConfig

    assert cache_rendering("cache/task0.h5") == SimConfig(camera_size=16).rendering()
    (ep,) = load_cache("cache/task0.h5")
    T = len(demo.actions)
    assert len(ep) == T and ep.instruction == demo.instruction and ep.init_state_id == 0
    import h5py

    with h5py.File("cache/task0.h5", "r") as f:  # the families depend on the policy: not cached
        assert set(f["demo_0"]) == {"actions", "proprio", "poses", "valid", "images"}
    from geocond.inputs import training_episodes
    from geocond.policies import get_policy

    (trained_on,) = training_episodes(get_policy("f0"), [ep], {"demo_0": np.zeros((T, 4), np.float32)}, interval=8)
    for fam, dim in FEATURE_DIMS.items():
        assert trained_on.features[fam].shape == (T, dim)
    assert ep.proprio.shape == (T, 8) and ep.valid.all()
    # replaying stored states reproduces the recorded poses and images exactly
    assert np.array_equal(ep.poses, demo.poses)
    assert np.array_equal(ep.images["agentview"], demo.images["agentview"])
    assert np.array_equal(ep.images["wrist"], demo.images["wrist"])
    assert np.allclose(ep.actions, demo.actions, atol=1e-6)
    # the cache is bound to the manifest's demos and to its own content (load_cache checked its digests)
    from geocond.data.cache import check_cache_source
    from geocond.hashing import sha256_file
    from geocond.model.vision import load_vision_features, vision_source

    check_cache_source("cache/task0.h5", "manifest.json")
    with h5py.File("cache/task0.h5", "r") as f:
        assert f.attrs["demos_sha256"] == sha256_file("demos/task0.hdf5")
        assert len(f.attrs["arrays_sha256"]) == len(f.attrs["images_sha256"]) == 64
    assert main(["vision-features", "--cache", "cache/task0.h5", "--settings", '{"backbone": {"source": "tiny"}}',
                 "--out", "vision/task0.h5"]) == 0  # checks the cache's images digest as it reads them
    assert vision_source("vision/task0.h5")["cache_sha256"] == sha256_file("cache/task0.h5")
    assert load_vision_features("vision/task0.h5")["demo_0"].shape[0] == T


def test_official_demos_replay_from_their_model_file_compiling_each_scene_once(monkeypatch):
    """Official demos carry no init_state_id/seed: their scene is rebuilt from model_file. The same
    XML twice in a row is compiled once, and the replays are identical."""
    import dataclasses

    monkeypatch.setenv("GEOCOND_SCENE_CACHE", "off")  # count robosuite's own compile of the task's scene

    from geocond.sim.libero_setup import ensure_libero

    ensure_libero()  # MUJOCO_GL=egl before mujoco is imported
    import mujoco

    from geocond.data.cache import replay_demo
    from geocond.data.expert import rollout_to_demo, run_expert
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    compiled = []
    real = mujoco.MjModel.from_xml_string
    monkeypatch.setattr(mujoco.MjModel, "from_xml_string", lambda *a, **k: compiled.append(1) or real(*a, **k))
    with LiberoTaskEnv(8, SimConfig(camera_size=16)) as env:
        assert len(compiled) == 1  # robosuite builds the task's scene
        r = run_expert(env, 1, seed=4, max_steps=25)
        demo = rollout_to_demo(env, r, 1, 4)
        official = dataclasses.replace(demo, init_state_id=None, seed=None)
        assert len(compiled) == 1  # resets and rendering reuse it
        first = replay_demo(env, official)
        renderer = env._renderer
        assert len(compiled) == 2
        poses = np.stack([o.poses() for o in first])
        assert np.allclose(poses, demo.poses, atol=1e-5)  # XML round trip rounds floats
        again = replay_demo(env, official)
        assert len(compiled) == 2 and env._renderer is renderer
        for x, y in zip(first, again):
            np.testing.assert_array_equal(x.poses(), y.poses())
            for cam in ("agentview", "wrist"):
                np.testing.assert_array_equal(x.images[cam], y.images[cam])
        env.reset(1, 4)  # a reset may move fixtures: the next demo compiles its scene again
        unrendered = replay_demo(env, official, render=False)
        assert len(compiled) == 3 and all(o.images == {} for o in unrendered)


def test_demos_runs_out_of_init_states(tmp_path, monkeypatch):
    from geocond.data import expert
    from geocond.errors import InputError

    class Fail:
        success = False
        steps = 1

    monkeypatch.setattr(expert, "run_expert", lambda env, i, s, *a, **k: Fail())
    with pytest.raises(InputError, match="only 0 of 2 requested demos"):
        expert.collect_demos(0, 2, tmp_path / "x.hdf5", camera_size=0)
