"""World-frame relabeling (Sec. 3.3).

``FrameRelabel(angle_deg, pivot)`` defines the rigid transform G = rotation by ``angle_deg``
about the world z-axis through ``pivot`` (default: the world origin, which in LIBERO-Spatial
is the table centre's vertical axis up to a few cm). Every pose handed to the policy is
relabeled ``T -> G T`` (positions ``p -> R_z (p - pivot) + pivot``, orientations
``R -> R_z R``): the EE, object and goal poses and the pose part of ``proprio`` (EE position and
axis-angle). Gripper finger positions and camera images are unchanged: the physical scene is
unchanged, only the coordinates the policy reads.

The policy's action is a world-frame OSC_POSE delta in the relabeled frame; before the
simulator executes it, its translation and its rotation vector are mapped back with the
inverse rotation ``R_z^T`` (a rotation vector v in the relabeled frame corresponds to
``R_z^T v`` in the world frame, since ``dR_world = R_z^T dR_policy R_z``). The gripper entry is
unchanged. The mapped action can exceed [-1, 1] per component (norms are preserved);
``LiberoTaskEnv.step`` clips it like any action.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from geocond.actions import rotate_action
from geocond.geometry import POSE, PROPRIO, axisangle_to_quat, quat_mul, quat_rot_z, quat_to_axisangle, rot_z


class FrameRelabel:
    def __init__(self, angle_deg: float, pivot=(0.0, 0.0, 0.0)):
        self.angle_deg = float(angle_deg)
        self.R = rot_z(np.deg2rad(self.angle_deg))
        self.q = quat_rot_z(np.deg2rad(self.angle_deg))  # the same rotation, xyzw
        self.pivot = np.asarray(pivot, dtype=np.float64).reshape(3)

    @property
    def identity(self) -> bool:
        return self.angle_deg % 360.0 == 0.0

    # ---- poses -------------------------------------------------------------------------
    def position(self, p) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        return (p - self.pivot) @ self.R.T + self.pivot

    def quat(self, q) -> np.ndarray:
        # A quaternion product keeps each quaternion's sign, so a relabeled sequence stays as
        # continuous as the original (a matrix round trip would force w >= 0 and make the EE's
        # axis-angle jump by ~2 pi where LIBERO's gripper-down w crosses zero).
        return quat_mul(self.q, q)

    def poses(self, poses) -> np.ndarray:
        """Relabel (..., 21) pose rows (:data:`geocond.geometry.POSE`)."""
        poses = np.array(poses, dtype=np.float64, copy=True)
        for body in POSE.bodies:
            poses[..., POSE.pos(body)] = self.position(poses[..., POSE.pos(body)])
            poses[..., POSE.quat(body)] = self.quat(poses[..., POSE.quat(body)])
        return poses

    def proprio(self, proprio) -> np.ndarray:
        """Relabel (..., 8) proprio rows (:data:`geocond.geometry.PROPRIO`); the gripper is not a pose."""
        p = np.array(proprio, dtype=np.float64, copy=True)
        p[..., PROPRIO.ee_pos] = self.position(p[..., PROPRIO.ee_pos])
        p[..., PROPRIO.ee_axisangle] = quat_to_axisangle(self.quat(axisangle_to_quat(p[..., PROPRIO.ee_axisangle])))
        return p.astype(np.asarray(proprio).dtype)

    def observation(self, obs):
        """A relabeled copy of a :class:`geocond.sim.env.Observation` (images untouched)."""
        return dataclasses.replace(
            obs,
            proprio=self.proprio(obs.proprio),
            ee_pos=self.position(obs.ee_pos),
            ee_quat=self.quat(obs.ee_quat),
            obj_pos=self.position(obs.obj_pos),
            obj_quat=self.quat(obs.obj_quat),
            goal_pos=self.position(obs.goal_pos),
            goal_quat=self.quat(obs.goal_quat),
        )

    # ---- actions -----------------------------------------------------------------------
    def action_to_world(self, action) -> np.ndarray:
        """Map a relabeled-frame action (translation, rotation vector, gripper) to the world frame."""
        return rotate_action(action, self.R.T)

    def action_to_policy(self, action) -> np.ndarray:
        """Inverse of :meth:`action_to_world` (relabels a world-frame action)."""
        return rotate_action(action, self.R)
