"""Pure-NumPy tests of the geometry, the action layout and the feature families (no simulator)."""

import numpy as np
import pytest

from geocond.actions import gripper_events, rotate_action
from geocond.conditions import CONDITIONS, get_condition
from geocond.errors import InputError
from geocond.features import (
    CONTROL_DT_S,
    DT_SCALE_S,
    FEATURE_DIMS,
    FEATURE_FAMILIES,
    TRANS_SCALE_M,
    EpisodeFrames,
    OnlineFeatures,
    compute_features,
    prev_gripper_commands,
    relative_poses,
    shuffle_valid,
)
from geocond.geometry import (
    POSE,
    axisangle_to_quat,
    mat_to_quat,
    quat_mul,
    quat_to_axisangle,
    quat_to_mat,
    rot_z,
    rotation_angle,
)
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


@pytest.mark.parametrize("interval", [1, 8])
def test_a_row_reads_only_its_frame_and_the_previous_tokens(interval):
    rng = np.random.default_rng(4)
    poses, actions = random_episode(rng, T=50)
    cmd = prev_gripper_commands(actions)
    frames = EpisodeFrames.from_arrays(poses, cmd)
    scrambled = poses.copy()
    before = 49 - interval  # the previous token's frame
    scrambled[:before] = rng.normal(size=(before, 21))  # every frame before it
    scrambled[before + 1 : 49] = rng.normal(size=(interval - 1, 21))  # and every frame in between
    other = EpisodeFrames.from_arrays(scrambled, cmd)
    for fam in FEATURE_FAMILIES.values():
        assert np.array_equal(fam.fn(frames, np.array([49]), interval),
                              fam.fn(other, np.array([49]), interval)), fam.name
    scrambled[before] = rng.normal(size=21)  # ... but g compares with frame t - n itself
    moved = EpisodeFrames.from_arrays(scrambled, cmd)
    assert not np.array_equal(FEATURE_FAMILIES["g"].fn(frames, np.array([49]), interval)[:, :4],
                              FEATURE_FAMILIES["g"].fn(moved, np.array([49]), interval)[:, :4])


# ---------------------------------------------------------------------------------------------
# The policy's frames: the features of a token describe the interval since the previous token
# ---------------------------------------------------------------------------------------------
def per_step_g(poses, cmd, valid, dt=CONTROL_DT_S):
    """The per-control-step g of the older version without the interval, verbatim: the reference
    that interval 1 must reproduce bit for bit."""
    T = len(poses)
    rows = np.arange(T)
    prev = np.maximum(rows - 1, 0)
    steps = np.full(T, float(dt))
    steps[0] = 0.0
    events = np.zeros(T, bool)
    events[1:] = gripper_events(cmd)[1:]
    g = np.zeros((T, 6))
    both = relative_poses(poses[np.concatenate([rows, prev])])
    po, ro, pg, rg = (x[:T] for x in both)
    po0, ro0, pg0, rg0 = (x[T:] for x in both)
    g[:, 0] = np.linalg.norm(po - po0, axis=-1) / TRANS_SCALE_M
    g[:, 1] = np.linalg.norm(pg - pg0, axis=-1) / TRANS_SCALE_M
    g[:, 2] = rotation_angle(np.swapaxes(ro0, -1, -2) @ ro) / np.pi
    g[:, 3] = rotation_angle(np.swapaxes(rg0, -1, -2) @ rg) / np.pi
    prev_ok = (rows > 0) & valid[rows] & valid[prev]
    g[~prev_ok, 0:4] = 0.0
    g[:, 4] = np.log1p(steps / DT_SCALE_S)
    g[:, 5] = events.astype(np.float64)
    g[~valid] = 0.0
    return g


def test_interval_one_features_equal_the_per_step_definition_bit_for_bit():
    rng = np.random.default_rng(6)
    poses, actions = random_episode(rng, T=120)
    valid = np.ones(120, bool)
    valid[[0, 9, 10, 40, 77]] = False
    cmd = prev_gripper_commands(actions)
    features = compute_features(poses, cmd, valid, interval=1)
    assert compute_features(poses, cmd, valid).keys() == features.keys()
    reference = per_step_g(poses, cmd, valid)
    assert reference[:, 5].sum() >= 6 and (reference[[11, 41, 78], 4] > 0).all()  # events; steps after gaps
    assert np.array_equal(features["g"].view(np.uint64), reference.view(np.uint64))
    for fam, arr in compute_features(poses, cmd, valid).items():  # interval 1 is the default
        assert np.array_equal(arr.view(np.uint64), features[fam].view(np.uint64)), fam


def chunk_event_episode(T=24):
    """Poses moving every step, the gripper closing at frame 3 (action 2 closes it)."""
    rng = np.random.default_rng(7)
    poses, actions = random_episode(rng, T=T)
    actions[:, 6] = np.where(np.arange(T) >= 2, 1.0, -1.0)
    return poses, prev_gripper_commands(actions)


def test_a_token_reads_the_interval_since_the_previous_tokens_frame_with_an_event_inside_the_chunk():
    poses, cmd = chunk_event_episode()
    assert np.flatnonzero(gripper_events(cmd)).tolist() == [3]
    g = compute_features(poses, cmd, interval=8)["g"]
    assert np.all(g[0] == 0)  # the first token: nothing before it
    assert g[8, 5] == 1.0 and g[16, 5] == 0.0  # the event at frame 3 lies in (0, 8], not in (8, 16]
    assert g[8, 4] == pytest.approx(np.log(1 + 0.4 / 0.05)) == g[16, 4]  # 0.4 s between the tokens
    po, ro, pg, rg = relative_poses(poses[[0, 8]])
    assert g[8, 0] == pytest.approx(np.linalg.norm(po[1] - po[0]) / 0.5)
    assert g[8, 1] == pytest.approx(np.linalg.norm(pg[1] - pg[0]) / 0.5)
    assert g[8, 2] == pytest.approx(rotation_angle(ro[0].T @ ro[1]) / np.pi)
    assert g[8, 3] == pytest.approx(rotation_angle(rg[0].T @ rg[1]) / np.pi)
    # Phase 3's first token (frame 3) has no previous token: no increments, dt 0; the event at its
    # frame is in its window (t - n, t].
    assert np.all(g[3, :5] == 0) and g[3, 5] == 1.0 and g[10, 5] == 1.0 and g[11, 5] == 0.0  # (2, 10] and (3, 11]


def test_per_step_features_are_not_the_policys_at_interval_8():
    """What the policy read in the older version without the interval: per-step increments, a constant dt of one step and an
    event flag on the event's own frame only."""
    poses, cmd = chunk_event_episode()
    valid = np.ones(len(poses), bool)
    per_step, at_8 = per_step_g(poses, cmd, valid), compute_features(poses, cmd, valid, interval=8)["g"]
    assert per_step[8, 5] == 0.0 and at_8[8, 5] == 1.0
    assert per_step[8, 4] == pytest.approx(np.log(2.0)) and at_8[8, 4] == pytest.approx(np.log(9.0))
    assert not np.allclose(per_step[8, :4], at_8[8, :4])


@pytest.mark.parametrize("interval", [1, 8])
def test_online_queries_every_n_frames_equal_the_offline_features_at_n_bit_for_bit(interval):
    rng = np.random.default_rng(8)
    poses, actions = random_episode(rng, T=90)
    actions[:, 6] = np.where((np.arange(90) % 19) < 9, -1.0, 1.0)  # events inside chunks
    valid = np.ones(90, bool)
    valid[[12, 13, 40, 56]] = False  # an invalid query frame (40, 56 at n = 8) and previous frame (48, 64)
    cmd = prev_gripper_commands(actions)
    off = compute_features(poses, cmd, valid, interval=interval)
    online = OnlineFeatures(interval=interval)
    queried = {}
    for t in range(90):
        if t % interval == 0:
            queried[t] = online.update(poses[t], cmd[t], bool(valid[t]))
        else:
            online.append(poses[t], cmd[t], bool(valid[t]))
    rows = sorted(queried)
    for fam in FEATURE_FAMILIES:
        assert np.array_equal(np.stack([queried[t][fam] for t in rows]), off[fam][rows]), fam
    if interval == 8:
        assert np.all(off["g"][[40, 56]] == 0) and np.all(off["g"][[48, 64], :4] == 0)
        assert (off["g"][[48, 64], 4] > 0).all()  # the time since then is real all the same
        assert off["g"][rows, 5].sum() >= 4  # events between tokens are seen


def test_the_clock_counts_control_steps_at_every_interval():
    poses, cmd = chunk_event_episode()
    one, eight = compute_features(poses, cmd, interval=1), compute_features(poses, cmd, interval=8)
    assert np.array_equal(one["clock"], eight["clock"]) and np.array_equal(one["rel14"], eight["rel14"])
    assert eight["clock"][16, 3] == 16 / 220  # progress in control steps, not tokens


def test_an_interval_that_is_not_a_whole_number_of_steps_is_rejected():
    poses, cmd = chunk_event_episode()
    for bad in (0, 2.5):
        with pytest.raises(ValueError, match="interval"):
            compute_features(poses, cmd, interval=bad)
        with pytest.raises(ValueError, match="interval"):
            OnlineFeatures(interval=bad)


class _Obs:
    def __init__(self, poses):
        self._poses = poses
        self.proprio = np.zeros(8)

    def poses(self):
        return self._poses


def _encoder_run(condition, interval, knockout=None):
    """Drives the rollout's scene-input encoder as PolicyRunner does: a query every ``interval``
    frames, the frames in between observed. Returns the episode and the gate input of each query."""
    from geocond.conditions import get_condition
    from geocond.evaluate.encoders import SceneInputEncoder

    rng = np.random.default_rng(9)
    poses, actions = random_episode(rng, T=40)
    actions[:, 6] = np.where(np.arange(40) >= 10, 1.0, -1.0)
    cmd = prev_gripper_commands(actions)
    enc = SceneInputEncoder(get_condition(condition), 0, None, interval=interval)
    enc.start(knockout, np.random.default_rng(0) if knockout else None)
    fed = {}
    for t in range(40):
        prev = np.r_[np.zeros(6), cmd[t]]  # the previous action's gripper entry is gripper_cmd[t]
        if t % interval == 0:
            fed[t] = enc(_Obs(poses[t]), prev).features
        else:
            enc.observe(_Obs(poses[t]), prev)
    return poses, cmd, fed


@pytest.mark.parametrize("condition, family", [("c1", "g"), ("c2", "rel14"), ("f0", "g"), ("b1", "clock")])
def test_the_rollout_encoder_feeds_the_features_at_the_policys_interval(condition, family):
    poses, cmd, fed = _encoder_run(condition, 8)
    off = compute_features(poses, cmd, interval=8)
    assert sorted(fed) == [0, 8, 16, 24, 32]
    for t, feats in fed.items():
        assert list(feats) == [family]
        assert np.array_equal(feats[family][0, 0].numpy(), off[family][t].astype(np.float32)), t
    assert off["g"][16, 5] == 1.0  # the event at frame 11 reaches the token at 16


def test_the_shuffle_knockout_draws_from_the_episodes_earlier_queries():
    poses, cmd, fed = _encoder_run("f0", 8, knockout="shuffle")
    g = compute_features(poses, cmd, interval=8)["g"].astype(np.float32)
    for t, feats in fed.items():
        drawn = feats["g"][0, 0].numpy()
        assert any(np.array_equal(drawn, g[s]) for s in range(0, t + 1, 8)), t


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
