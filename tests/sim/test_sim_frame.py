"""Frame relabeling as pure geometry (no simulator)."""

import numpy as np

from geocond.geometry import PROPRIO, quat_to_axisangle, quat_to_mat, rot_z
from geocond.sim.frame import FrameRelabel


def gripper_down_sequence(n=20):
    """EE quaternions near LIBERO's gripper-down orientation whose w crosses zero."""
    w = np.linspace(-0.02, 0.02, n)
    q = np.stack([np.ones(n), 0.01 * np.ones(n), np.zeros(n), w], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_relabeled_orientation_is_the_rotated_matrix():
    relabel = FrameRelabel(45.0)
    q = gripper_down_sequence()[3]
    np.testing.assert_allclose(quat_to_mat(relabel.quat(q)), rot_z(np.pi / 4) @ quat_to_mat(q), atol=1e-12)


def test_relabeled_quaternions_and_axis_angles_stay_continuous():
    relabel = FrameRelabel(45.0)
    qs = gripper_down_sequence()
    rq = np.stack([relabel.quat(q) for q in qs])
    assert np.abs(np.diff(rq, axis=0)).max() < 0.01
    proprio = np.stack([PROPRIO.make(np.zeros(3), q, np.zeros(2)) for q in qs])
    relabeled = relabel.proprio(proprio)
    assert np.abs(np.diff(relabeled[:, 3:6], axis=0)).max() < 0.05
    np.testing.assert_allclose(relabeled[:, 3:6], quat_to_axisangle(rq), atol=1e-5)


def test_actions_map_to_the_world_frame_and_back_and_positions_and_proprio_into_the_frame():
    relabel = FrameRelabel(90.0)
    action = np.array([1.0, 0.0, 0.2, 0.0, 0.0, 0.3, 1.0])
    world = relabel.action_to_world(action)
    # +x in a frame rotated by +90 deg is -y in the world: world = R^T policy
    np.testing.assert_allclose(world[:3], rot_z(-np.pi / 2) @ action[:3], atol=1e-12)
    assert np.allclose(world[:3], [0.0, -1.0, 0.2]) and np.allclose(world[3:6], [0, 0, 0.3]) and world[6] == 1.0
    np.testing.assert_allclose(relabel.action_to_policy(world), action, atol=1e-12)
    # a world displacement relabeled equals the policy's action
    assert np.allclose(relabel.position(world[:3]), action[:3])
    p = np.array([0.1, 0.2, 0.3, *quat_to_axisangle(np.array([0, 0, np.sin(0.2), np.cos(0.2)])), 0.04, -0.04])
    rp = relabel.proprio(p)
    assert np.allclose(rp[:3], [-0.2, 0.1, 0.3]) and np.allclose(rp[6:], p[6:])
    assert np.isclose(rp[5], 0.4 + np.pi / 2)
