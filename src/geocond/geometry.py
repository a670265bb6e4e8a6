"""Rotations, quaternions and the pose layouts every module reads (pure NumPy).

Quaternions are (x, y, z, w), as robosuite returns them. All functions are vectorised over
leading dimensions.

Layouts (one home for each offset):

* :data:`POSE` -- the 21-d pose row of one frame, world or relabeled frame::

      ee_pos[0:3] ee_quat[3:7] obj_pos[7:10] obj_quat[10:14] goal_pos[14:17] goal_quat[17:21]

  "obj" is the manipulated object (LIBERO ``obj_of_interest[0]``), "goal" the target
  (``obj_of_interest[1]``).
* :data:`PROPRIO` -- the env's 8-d proprio: EE position (3), EE axis-angle (3, robosuite's
  ``quat2axisangle``), gripper finger qpos (2).

Quaternion signs. q and -q are one rotation; LIBERO's EE orientation sits near a half-turn about
a horizontal axis (w ~ 0, crossing zero within a demo), so a fixed hemisphere rule flips the sign,
and the axis-angle by ~2 pi, from one step to the next. :func:`continuous_quats` (offline) and
:class:`QuatSigns` (online, the same function on each new frame) keep an episode's quaternions in
the hemisphere of the previous frame's, starting from the hemisphere of a fixed reference
(:data:`QUAT_REFERENCES`).

Why not ``scipy.spatial.transform.Rotation``: these few formulas are what the recorded episodes
were computed with; swapping the arithmetic changes results in the last bits, and a rollout in
the simulator carries such differences into every later step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


# ---------------------------------------------------------------------------------------
# Quaternions and rotation matrices
# ---------------------------------------------------------------------------------------
def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    return q / np.where(n > 0, n, 1.0)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    q = quat_normalize(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty(q.shape[:-1] + (3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - z * w)
    m[..., 0, 2] = 2 * (x * z + y * w)
    m[..., 1, 0] = 2 * (x * y + z * w)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - x * w)
    m[..., 2, 0] = 2 * (x * z - y * w)
    m[..., 2, 1] = 2 * (y * z + x * w)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (xyzw, w >= 0)."""
    m = np.asarray(m, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, r in enumerate(flat):
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
            q = [0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
        elif r[1, 1] > r[2, 2]:
            s = np.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
            q = [(r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
        else:
            s = np.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
            q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s]
        q = np.asarray(q)
        out[i] = q if q[3] >= 0 else -q
    return quat_normalize(out).reshape(m.shape[:-2] + (4,))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a*b (xyzw)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_to_axisangle(q: np.ndarray) -> np.ndarray:
    """xyzw quaternion -> axis-angle vector (robosuite's ``quat2axisangle`` convention)."""
    q = quat_normalize(q)
    w = np.clip(q[..., 3], -1.0, 1.0)
    den = np.sqrt(np.maximum(1.0 - w * w, 0.0))
    angle = 2.0 * np.arccos(w)
    scale = np.where(den > 1e-12, angle / np.where(den > 1e-12, den, 1.0), 0.0)
    return q[..., :3] * scale[..., None]


def axisangle_to_quat(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    axis = np.where(angle > 1e-12, v / np.where(angle > 1e-12, angle, 1.0), 0.0)
    return np.concatenate([axis * np.sin(angle / 2), np.cos(angle / 2)], axis=-1)


def rotation_angle(m: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) of rotation matrices."""
    tr = np.trace(m, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_rot_z(angle_rad: float) -> np.ndarray:
    """The quaternion (xyzw) of :func:`rot_z`."""
    half = angle_rad / 2.0
    return np.array([0.0, 0.0, np.sin(half), np.cos(half)])


def rotate_rows(vectors: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """``R v`` for row vectors (..., 3) and rotations (..., 3, 3) or one (3, 3)."""
    return np.einsum("...ij,...j->...i", rotation, vectors)


# ---------------------------------------------------------------------------------------
# Layouts
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PoseLayout:
    """Named slices of a pose row: for each body, a position (3) then a quaternion (4)."""

    bodies: tuple[str, ...] = ("ee", "obj", "goal")

    @property
    def dim(self) -> int:
        return 7 * len(self.bodies)

    def pos(self, body: str) -> slice:
        o = 7 * self.bodies.index(body)
        return slice(o, o + 3)

    def quat(self, body: str) -> slice:
        o = 7 * self.bodies.index(body) + 3
        return slice(o, o + 4)

    def split(self, poses) -> dict[str, np.ndarray]:
        """``{"ee_pos": (..., 3), "ee_quat": (..., 4), ...}`` views of (..., dim) poses."""
        poses = np.asarray(poses, dtype=np.float64)
        if poses.shape[-1] != self.dim:
            raise ValueError(f"poses: expected last dimension {self.dim}, got {poses.shape}")
        out = {}
        for body in self.bodies:
            out[f"{body}_pos"] = poses[..., self.pos(body)]
            out[f"{body}_quat"] = poses[..., self.quat(body)]
        return out

    def pack(self, **parts) -> np.ndarray:
        """The (dim,) row from ``ee_pos=..., ee_quat=..., ...`` (every body's position and quaternion)."""
        return np.concatenate([np.asarray(parts[f"{b}_{k}"], dtype=np.float64)
                               for b in self.bodies for k in ("pos", "quat")]).astype(np.float64)

    def valid(self, poses) -> np.ndarray:
        """(T,) bool: every entry finite and every quaternion of (roughly) unit norm."""
        p = np.asarray(poses)
        ok = np.all(np.isfinite(p), axis=1)
        for body in self.bodies:
            ok &= np.linalg.norm(np.nan_to_num(p[:, self.quat(body)]), axis=1) > 0.5
        return ok


POSE = PoseLayout()
POSE_DIM = POSE.dim


class ProprioLayout:
    """The env's proprio row: EE position, EE axis-angle, gripper finger qpos."""

    ee_pos = slice(0, 3)
    ee_axisangle = slice(3, 6)
    gripper = slice(6, 8)
    dim = 8

    def make(self, ee_pos, ee_quat, gripper_qpos) -> np.ndarray:
        return np.concatenate([ee_pos, quat_to_axisangle(ee_quat), gripper_qpos]).astype(np.float32)


PROPRIO = ProprioLayout()


# ---------------------------------------------------------------------------------------
# Quaternion sign continuity
# ---------------------------------------------------------------------------------------
QUAT_REFERENCES: dict[str, np.ndarray] = {
    "ee": np.array([1.0, 0.0, 0.0, 0.0]),  # LIBERO's gripper-down home orientation
    "obj": np.array([0.0, 0.0, 0.0, 1.0]),
    "goal": np.array([0.0, 0.0, 0.0, 1.0]),
}


def continuous_quats(quats, reference, prev=None) -> np.ndarray:
    """(T, 4) quaternions with signs chosen so that consecutive rows have ``dot >= 0``; the first
    row's sign follows ``prev`` (the previous frame's, if any) or else ``reference``."""
    q = quat_normalize(np.asarray(quats, dtype=np.float64).reshape(-1, 4)).copy()
    last = np.asarray(reference if prev is None else prev, dtype=np.float64)
    for t in range(len(q)):
        if float(q[t] @ last) < 0.0:
            q[t] = -q[t]
        last = q[t]
    return q


class QuatSigns:
    """:func:`continuous_quats` for every body of :data:`POSE`, carried across calls within one
    episode (``reset`` per episode): offline one call with the whole episode, online one per frame."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._prev: dict[str, np.ndarray | None] = {b: None for b in POSE.bodies}

    def apply(self, poses) -> np.ndarray:
        """(T, 21) poses with sign-continuous quaternions (continuing from the previous call)."""
        p = np.array(poses, dtype=np.float64, copy=True).reshape(-1, POSE_DIM)
        for body in POSE.bodies:
            q = continuous_quats(p[:, POSE.quat(body)], QUAT_REFERENCES[body], self._prev[body])
            p[:, POSE.quat(body)] = q
            if len(q):
                self._prev[body] = q[-1]
        return p
