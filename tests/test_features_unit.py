"""Pure-NumPy tests of the geometry, the action layout and the feature families (no simulator)."""

import numpy as np
import pytest

from geocond.actions import gripper_events, rotate_action
from geocond.conditions import CONDITIONS, get_condition
from geocond.errors import InputError
from geocond.features import (
    FEATURE_DIMS,
    FEATURE_FAMILIES,
    EpisodeFrames,
    OnlineFeatures,
    compute_features,
    prev_gripper_commands,
    shuffle_valid,
)
from geocond.geometry import POSE, axisangle_to_quat, mat_to_quat, quat_mul, quat_to_axisangle, quat_to_mat, rot_z
from geocond.sim.frame import FrameRelabel


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_episode(rng, T=40):
    poses = np.zeros((T, 21))
    for o in (0, 7, 14):
        poses[:, o : o + 3] = np.cumsum(rng.normal(scale=0.01, size=(T, 3)), axis=0) + rng.normal(size=3)
        poses[:, o + 3 : o + 7] = random_quats(rng, T)
    actions = rng.uniform(-1, 1, size=(T, 7))
    actions[:, 6] = np.where(np.arange(T) % 13 < 6, -1.0, 1.0)
    return poses, actions


def test_quaternion_helpers_round_trip():
    rng = np.random.default_rng(0)
    q = random_quats(rng, 50)
    q2 = mat_to_quat(quat_to_mat(q))
    assert np.allclose(np.abs(np.sum(q * q2, axis=1)), 1.0, atol=1e-9)
    v = quat_to_axisangle(q)
    assert np.allclose(quat_to_mat(axisangle_to_quat(v)), quat_to_mat(q), atol=1e-9)
    assert np.allclose(quat_to_mat(quat_mul(q[:5], q[5:10])), quat_to_mat(q[:5]) @ quat_to_mat(q[5:10]))


def test_shapes_match_registry():
    rng = np.random.default_rng(1)
    poses, actions = random_episode(rng)
    f = compute_features(poses, prev_gripper_commands(actions))
    for fam, dim in FEATURE_DIMS.items():
        assert f[fam].shape == (len(poses), dim)
    assert np.all(f["g"][0, :4] == 0) and f["g"][0, 4] == 0
    assert np.allclose(f["g"][1:, 4], np.log(2.0))


def test_event_flags_are_causal_sign_changes():
    cmd = prev_gripper_commands(np.array([[0] * 6 + [g] for g in (-1, -1, 1, 1, -1)], float))
    assert cmd.tolist() == [-1, -1, -1, 1, 1]
    assert gripper_events(cmd).tolist() == [False, False, False, True, False]
    assert gripper_events([0.0, -1.0, 0.5]).tolist() == [False, False, True]  # zero counts as open


@pytest.mark.parametrize("angle", [45.0, 90.0, -30.0])
def test_relative_features_invariant_absolute_changed(angle):
    rng = np.random.default_rng(2)
    poses, actions = random_episode(rng)
    fr = FrameRelabel(angle, pivot=(0.1, -0.2, 0.0))
    rel = fr.poses(poses)
    cmd = prev_gripper_commands(actions)
    a, b = compute_features(poses, cmd), compute_features(rel, cmd)
    for fam in ("g", "rel14", "clock"):
        assert np.allclose(a[fam], b[fam], atol=1e-9), fam
    assert np.abs(rel[:, 0:3] - poses[:, 0:3]).max() > 0.05  # absolute positions change
    assert np.abs(rel[:, 3:7] - poses[:, 3:7]).max() > 0.05  # and orientations


def test_online_features_equal_the_offline_ones_to_the_last_bit_with_invalid_frames():
    rng = np.random.default_rng(3)
    poses, actions = random_episode(rng, T=300)
    valid = np.ones(300, bool)
    valid[[5, 6, 30]] = False
    cmd = prev_gripper_commands(actions)
    off = compute_features(poses, cmd, valid)
    on = OnlineFeatures()
    rows = [on.update(poses[t], cmd[t], bool(valid[t])) for t in range(300)]
    for fam in FEATURE_FAMILIES:  # the same functions on the same rows: equal to the last bit
        assert np.array_equal(np.stack([r[fam] for r in rows]), off[fam]), fam
    assert off["g"][:, 5].sum() >= 2  # close and open events
    assert np.all(off["g"][[5, 6, 30]] == 0) and np.all(off["g"][[7, 31], :4] == 0)
    assert np.all(off["rel14"][[5, 6, 30]] == 0)


def test_a_row_reads_only_its_frame_and_the_one_before():
    rng = np.random.default_rng(4)
    poses, actions = random_episode(rng, T=50)
    cmd = prev_gripper_commands(actions)
    frames = EpisodeFrames.from_arrays(poses, cmd)
    scrambled = poses.copy()
    scrambled[:48] = rng.normal(size=(48, 21))  # every frame before t - 1 = 48
    other = EpisodeFrames.from_arrays(scrambled, cmd)
    for fam in FEATURE_FAMILIES.values():
        assert np.array_equal(fam.fn(frames, np.array([49])), fam.fn(other, np.array([49]))), fam.name


def test_conditions_and_cache_take_the_families_widths():
    assert FEATURE_DIMS == {"g": 6, "rel14": 14, "clock": 6}
    for cond in CONDITIONS.values():
        assert set(cond.feature_families) <= set(FEATURE_FAMILIES)


def test_an_unknown_condition_is_an_input_error_naming_the_known_ones():
    with pytest.raises(InputError, match="unknown condition 'c9'; known: c0, c1, c2, f0, f0-shuffled, b1"):
        get_condition("c9")


def test_pose_layout_names_every_slice():
    assert POSE.dim == 21 and POSE.pos("obj") == slice(7, 10) and POSE.quat("goal") == slice(17, 21)
    row = POSE.pack(ee_pos=[1, 2, 3], ee_quat=[0, 0, 0, 1], obj_pos=[4, 5, 6], obj_quat=[0, 0, 1, 0],
                    goal_pos=[7, 8, 9], goal_quat=[0, 1, 0, 0])
    assert row[POSE.pos("goal")].tolist() == [7, 8, 9] and POSE.split(row)["obj_quat"].tolist() == [0, 0, 1, 0]


def test_rotate_action_is_the_relabelings_rotation():
    rng = np.random.default_rng(5)
    a = rng.uniform(-1, 1, (20, 7))
    r = np.stack([rot_z(x) for x in rng.uniform(-3, 3, 20)])
    out = rotate_action(a, r)
    assert np.allclose(out[:, :3], np.einsum("nij,nj->ni", r, a[:, :3]))
    assert np.allclose(out[:, 3:6], np.einsum("nij,nj->ni", r, a[:, 3:6])) and np.array_equal(out[:, 6], a[:, 6])
    fr = FrameRelabel(30.0)
    assert np.array_equal(fr.action_to_world(a[0]), rotate_action(a[0], fr.R.T))


def test_shuffle_valid_keeps_invalid_rows():
    f = np.arange(20, dtype=float).reshape(10, 2)
    valid = np.ones(10, bool)
    valid[[2, 7]] = False
    f[~valid] = 0
    s = shuffle_valid(f, valid, np.random.default_rng(0))
    assert np.all(s[~valid] == 0)
    assert sorted(map(tuple, s[valid])) == sorted(map(tuple, f[valid]))
