"""Per-frame conditioning features (pure NumPy; no simulator import).

Pose layout used throughout (``POSE_DIM = 21`` per frame, world or policy frame)::

    ee_pos[0:3] ee_quat[3:7] obj_pos[7:10] obj_quat[10:14] goal_pos[14:17] goal_quat[17:21]

Quaternions are (x, y, z, w). "Object" is the manipulated object (LIBERO ``obj_of_interest[0]``),
"goal" the target (``obj_of_interest[1]``). ``T_a`` denotes the rigid pose (R_a, p_a).

Gripper commands: ``gripper_cmd[t]`` is the gripper entry of the action executed *before*
frame t (``a_{t-1}[6]``; for t=0 the settle no-op's -1, "open"). This keeps every feature
causal: frame t never sees the action it is asked to predict. :func:`prev_gripper_commands`
builds it from an episode's actions. An *event boundary* at frame t (t >= 1) is a sign change
``sign(gripper_cmd[t]) != sign(gripper_cmd[t-1])``, i.e. the last executed action toggled the
gripper.

``g`` -- increments g_t (T, 6), Sec. 2 "Gate conditioning". With the object pose relative to the
EE, ``X_t = T_ee,t^-1 T_obj,t`` (and ``Y_t`` likewise for the goal):

    g[:,0] = ||p(X_t) - p(X_{t-1})|| / 0.5 m       object translation-increment norm
    g[:,1] = ||p(Y_t) - p(Y_{t-1})|| / 0.5 m       goal translation-increment norm
    g[:,2] = angle(R(X_{t-1})^T R(X_t)) / pi       object rotation-increment angle
    g[:,3] = angle(R(Y_{t-1})^T R(Y_t)) / pi       goal rotation-increment angle
    g[:,4] = log(1 + dt_t / 0.05 s)                 dt_t = time since previous frame (0 at t=0)
    g[:,5] = event-boundary flag (0/1)

p(X) is the relative translation expressed in the EE frame, ``R_ee^T (p_obj - p_ee)``. Because
X_t and Y_t are unchanged when every pose is left-multiplied by one rigid transform G
(``(G T_ee)^-1 (G T_obj) = T_ee^-1 T_obj``), g is invariant under frame relabeling. Frame 0
has zero increments; a row is all zeros where ``valid[t]`` is false, and its four pose
increments are zero where ``valid[t-1]`` is false.

``rel14`` -- relative geometry (T, 14), Table 1:

    [0:3]   p(X_t)  object position in the EE frame
    [3:6]   p(Y_t)  goal position in the EE frame
    [6:9]   R_ee^T z_obj   object z-axis in the EE frame
    [9:12]  R_ee^T z_goal  goal z-axis in the EE frame
    [12:14] (cos, sin) of the object's yaw relative to the goal: the object's x-axis expressed
            in the goal frame, projected on the goal's xy plane and normalised ((1, 0) if it is
            parallel to the goal's z-axis)

All 14 entries depend only on relative poses, hence are invariant under a common rigid
transform. Rows where ``valid`` is false are zero.

``clock`` -- clock channels (T, 6) for the b1 control; no geometry content. With ``s_t`` the
number of frames since the last event boundary (or since t = 0) and ``H = CLOCK_HORIZON_STEPS``
(220, the paper's rollout limit; a fixed constant of the features, so training and evaluation
agree whatever step limit a profile's rollouts use):

    [0] log(1 + s_t) / log(1 + H)     local: time since last gripper event
    [1] sin(2 pi s_t / 40)            local: phase within the current segment (period 2 s)
    [2] cos(2 pi s_t / 40)
    [3] t / H                         global: episode progress
    [4] sin(2 pi t / H)               global phase
    [5] cos(2 pi t / H)

:class:`OnlineFeatures` produces exactly the same rows step by step during rollouts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POSE_DIM = 21
TRANS_SCALE_M = 0.5
DT_SCALE_S = 0.05
CONTROL_DT_S = 0.05
CLOCK_HORIZON_STEPS = 220  # H of the clock channels (see above)
# The action that holds the arm still with the gripper open: what settles a reset scene, and the
# "previous action" a policy sees before its first step (training and rollouts alike).
NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)
LOCAL_PERIOD_STEPS = 40
FEATURE_FUNCS = ("g", "rel14", "clock")


# ---------------------------------------------------------------------------------------
# Quaternion / rotation helpers (xyzw), vectorised over leading dimensions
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


# ---------------------------------------------------------------------------------------
# Pose handling
# ---------------------------------------------------------------------------------------
def split_poses(poses: np.ndarray) -> dict[str, np.ndarray]:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape[-1] != POSE_DIM:
        raise ValueError(f"poses: expected last dimension {POSE_DIM}, got {poses.shape}")
    return {
        "ee_pos": poses[..., 0:3],
        "ee_quat": poses[..., 3:7],
        "obj_pos": poses[..., 7:10],
        "obj_quat": poses[..., 10:14],
        "goal_pos": poses[..., 14:17],
        "goal_quat": poses[..., 17:21],
    }


def _relative(poses: np.ndarray):
    """Object and goal poses in the EE frame: (p_obj_rel, R_obj_rel, p_goal_rel, R_goal_rel)."""
    s = split_poses(poses)
    r_ee = quat_to_mat(s["ee_quat"])
    r_ee_t = np.swapaxes(r_ee, -1, -2)
    out = []
    for name in ("obj", "goal"):
        p = np.einsum("...ij,...j->...i", r_ee_t, s[f"{name}_pos"] - s["ee_pos"])
        r = r_ee_t @ quat_to_mat(s[f"{name}_quat"])
        out += [p, r]
    return out


def _valid_mask(valid, n: int) -> np.ndarray:
    if valid is None:
        return np.ones(n, dtype=bool)
    v = np.asarray(valid, dtype=bool).reshape(-1)
    if v.shape[0] != n:
        raise ValueError(f"valid: expected {n} entries, got {v.shape[0]}")
    return v


def prev_gripper_commands(actions: np.ndarray, initial: float = -1.0) -> np.ndarray:
    """``gripper_cmd[t] = actions[t-1, 6]`` (``initial`` at t=0): the causal gripper command."""
    a = np.asarray(actions, dtype=np.float64)
    out = np.empty(len(a))
    if len(a):
        out[0] = initial
        out[1:] = a[:-1, 6]
    return out


def event_flags(gripper_cmd: np.ndarray) -> np.ndarray:
    """1.0 at frames t >= 1 where the sign of the gripper command changed, else 0."""
    c = np.sign(np.asarray(gripper_cmd, dtype=np.float64))
    c = np.where(c == 0, -1.0, c)  # a zero command counts as "open"
    f = np.zeros(len(c))
    if len(c) > 1:
        f[1:] = (c[1:] != c[:-1]).astype(np.float64)
    return f


def _dt_array(n: int, dt) -> np.ndarray:
    """Per-frame time since the previous frame; ``dt`` is a scalar or (n,) timestamps' diffs."""
    if np.ndim(dt) == 0:
        d = np.full(n, float(dt))
    else:
        d = np.asarray(dt, dtype=np.float64).reshape(-1)
        if d.shape[0] != n:
            raise ValueError(f"dt: expected a scalar or {n} values, got {d.shape[0]}")
        d = d.copy()
    if n:
        d[0] = 0.0
    return d


# ---------------------------------------------------------------------------------------
# Offline features
# ---------------------------------------------------------------------------------------
def increments_g(poses, gripper_cmd, valid=None, dt=CONTROL_DT_S) -> np.ndarray:
    """(T, 6) invariant increments g_t (see module docstring)."""
    poses = np.asarray(poses, dtype=np.float64)
    n = poses.shape[0]
    v = _valid_mask(valid, n)
    g = np.zeros((n, 6))
    if n == 0:
        return g
    po, ro, pg, rg = _relative(poses)
    prev_ok = np.zeros(n, dtype=bool)
    prev_ok[1:] = v[1:] & v[:-1]
    g[1:, 0] = np.linalg.norm(po[1:] - po[:-1], axis=-1) / TRANS_SCALE_M
    g[1:, 1] = np.linalg.norm(pg[1:] - pg[:-1], axis=-1) / TRANS_SCALE_M
    g[1:, 2] = rotation_angle(np.swapaxes(ro[:-1], -1, -2) @ ro[1:]) / np.pi
    g[1:, 3] = rotation_angle(np.swapaxes(rg[:-1], -1, -2) @ rg[1:]) / np.pi
    g[~prev_ok, 0:4] = 0.0
    g[:, 4] = np.log1p(_dt_array(n, dt) / DT_SCALE_S)
    g[:, 5] = event_flags(gripper_cmd)
    g[~v] = 0.0
    return g


def _yaw_cos_sin(r_goal_rel: np.ndarray, r_obj_rel: np.ndarray) -> np.ndarray:
    x_in_goal = np.einsum("...ji,...j->...i", r_goal_rel, r_obj_rel[..., :, 0])
    xy = x_in_goal[..., :2]
    norm = np.linalg.norm(xy, axis=-1, keepdims=True)
    safe = norm > 1e-9
    out = np.where(safe, xy / np.where(safe, norm, 1.0), 0.0)
    out[..., 0] = np.where(safe[..., 0], out[..., 0], 1.0)
    return out


def relative_geometry(poses, valid=None) -> np.ndarray:
    """(T, 14) relative geometry (see module docstring)."""
    poses = np.asarray(poses, dtype=np.float64)
    n = poses.shape[0]
    v = _valid_mask(valid, n)
    out = np.zeros((n, 14))
    if n == 0:
        return out
    po, ro, pg, rg = _relative(poses)
    out[:, 0:3] = po
    out[:, 3:6] = pg
    out[:, 6:9] = ro[..., :, 2]
    out[:, 9:12] = rg[..., :, 2]
    out[:, 12:14] = _yaw_cos_sin(rg, ro)
    out[~v] = 0.0
    return out


def clock_channels(gripper_cmd, max_steps: int) -> np.ndarray:
    """(T, 6) clock channels: three local, three global (see module docstring)."""
    flags = event_flags(gripper_cmd)
    n = len(flags)
    out = np.zeros((n, 6))
    s = 0
    h = float(max_steps)
    for t in range(n):
        s = 0 if (t == 0 or flags[t] > 0) else s + 1
        out[t] = _clock_row(t, s, h)
    return out


def _clock_row(t: int, s: int, h: float) -> np.ndarray:
    ph_l = 2 * np.pi * s / LOCAL_PERIOD_STEPS
    ph_g = 2 * np.pi * t / h
    return np.array(
        [np.log1p(s) / np.log1p(h), np.sin(ph_l), np.cos(ph_l), t / h, np.sin(ph_g), np.cos(ph_g)]
    )


def compute_features(poses, gripper_cmd, valid=None, dt=CONTROL_DT_S, max_steps: int = CLOCK_HORIZON_STEPS) -> dict:
    """All three families at once: ``{"g": (T,6), "rel14": (T,14), "clock": (T,6)}``."""
    return {
        "g": increments_g(poses, gripper_cmd, valid, dt),
        "rel14": relative_geometry(poses, valid),
        "clock": clock_channels(gripper_cmd, max_steps),
    }


def shuffle_valid(features: np.ndarray, valid, rng: np.random.Generator) -> np.ndarray:
    """Permute the rows of ``features`` over the valid timesteps of one episode (f0-shuffled);
    invalid rows stay in place (and stay zero)."""
    f = np.array(features, copy=True)
    idx = np.flatnonzero(_valid_mask(valid, len(f)))
    f[idx] = f[rng.permutation(idx)]
    return f


# ---------------------------------------------------------------------------------------
# Online features
# ---------------------------------------------------------------------------------------
@dataclass
class _Prev:
    po: np.ndarray
    ro: np.ndarray
    pg: np.ndarray
    rg: np.ndarray


class OnlineFeatures:
    """Per-step features during a rollout; row t equals the offline row t.

    Usage: ``reset()`` at episode start, then for each frame ``update(poses_t, gripper_cmd_t,
    valid_t)`` where ``gripper_cmd_t`` is the gripper entry of the action executed just before
    this frame (-1 at t = 0) -- see :func:`prev_gripper_commands`.
    """

    def __init__(self, max_steps: int = CLOCK_HORIZON_STEPS, dt: float = CONTROL_DT_S):
        self.max_steps = int(max_steps)
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self._s = 0
        self._prev: _Prev | None = None
        self._prev_valid = False
        self._prev_sign: float | None = None

    def update(self, poses_t, gripper_cmd_t: float, valid_t: bool = True, dt: float | None = None) -> dict:
        p = np.asarray(poses_t, dtype=np.float64).reshape(1, POSE_DIM)
        po, ro, pg, rg = _relative(p)
        sign = np.sign(float(gripper_cmd_t)) or -1.0
        flag = 1.0 if (self._prev_sign is not None and sign != self._prev_sign) else 0.0
        t = self.t
        g = np.zeros(6)
        if valid_t:
            if t > 0 and self._prev_valid and self._prev is not None:
                q = self._prev
                g[0] = np.linalg.norm(po[0] - q.po) / TRANS_SCALE_M
                g[1] = np.linalg.norm(pg[0] - q.pg) / TRANS_SCALE_M
                g[2] = rotation_angle(q.ro.T @ ro[0]) / np.pi
                g[3] = rotation_angle(q.rg.T @ rg[0]) / np.pi
            step_dt = 0.0 if t == 0 else (self.dt if dt is None else float(dt))
            g[4] = np.log1p(step_dt / DT_SCALE_S)
            g[5] = flag
            rel = np.zeros(14)
            rel[0:3], rel[3:6] = po[0], pg[0]
            rel[6:9], rel[9:12] = ro[0][:, 2], rg[0][:, 2]
            rel[12:14] = _yaw_cos_sin(rg, ro)[0]
        else:
            rel = np.zeros(14)
        self._s = 0 if (t == 0 or flag > 0) else self._s + 1
        clock = _clock_row(t, self._s, float(self.max_steps))
        self._prev = _Prev(po[0], ro[0], pg[0], rg[0])
        self._prev_valid = bool(valid_t)
        self._prev_sign = sign
        self.t += 1
        return {"g": g, "rel14": rel, "clock": clock}
