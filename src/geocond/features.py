"""Conditioning features at the policy's frames: a registry of families, one function each (pure NumPy).

A policy executes ``open_loop_steps`` = n actions per query, so it reads a token every n control
steps: frames t = p, p + n, p + 2n, ... (training: each phase p of a demonstration,
:class:`geocond.train.batching.EpisodeBatcher`; rollouts: queries at 0, n, 2n, ...,
:class:`geocond.evaluate.rollout.PolicyRunner`). Every family describes those frames: it is
computed by one function ``fn(frames, rows, interval) -> (len(rows), width)`` over the
:class:`EpisodeFrames` of one episode, with ``interval`` = n, the spacing of the policy's frames
(1: a token every control step). Training computes it once with every row of a demonstration
(:func:`compute_features`, from the cache's poses, actions and valid mask:
:func:`geocond.inputs.training_episodes`), each phase's tokens then take their rows; a rollout
appends each new frame to its :class:`EpisodeFrames` and calls the same function for the newest
row at a query (:class:`OnlineFeatures`), so online equals offline by construction. Each family
reads a bounded window (the row and the n frames before it) plus a counter the episode keeps as
frames arrive (the steps since the last event), so a step costs the same at t = 200 as at t = 1
(``bench/bench_features.py``).

Inputs per frame t (see :class:`EpisodeFrames`): the 21-d pose row (:data:`geocond.geometry.POSE`:
EE, object and goal positions and xyzw quaternions), ``gripper_cmd[t]``, the gripper entry of the
action executed *before* frame t (``a_{t-1}[6]``; the no-op's -1 at t = 0: every feature is
causal, frame t never sees the action it is asked to predict; :func:`prev_gripper_commands`),
``valid[t]`` (poses usable) and ``dt[t]``, the time since frame t - 1 (0 at t = 0). An *event* at
frame t >= 1 is a sign change of ``gripper_cmd`` (:func:`geocond.actions.gripper_events`): the last
executed action toggled the gripper. Events are detected per control step, whatever n.

``g`` -- increments g_t (6), Sec. 2 "Gate conditioning": what changed since the previous token's
frame t - n. With the object pose relative to the EE, ``X_t = T_ee,t^-1 T_obj,t`` (and ``Y_t``
likewise for the goal)::

    g[0] = ||p(X_t) - p(X_{t-n})|| / 0.5 m       object translation-increment norm
    g[1] = ||p(Y_t) - p(Y_{t-n})|| / 0.5 m       goal translation-increment norm
    g[2] = angle(R(X_{t-n})^T R(X_t)) / pi       object rotation-increment angle
    g[3] = angle(R(Y_{t-n})^T R(Y_t)) / pi       goal rotation-increment angle
    g[4] = log(1 + dt / 0.05 s)                  dt = real time since frame t - n: the sum of
                                                 dt[s] over s in (t - n, t] (n = 1: dt[t] itself)
    g[5] = event flag (0/1)                      1 if a gripper event happened at a frame in (t - n, t]

p(X) is the relative translation in the EE frame, ``R_ee^T (p_obj - p_ee)``. X_t and Y_t are
unchanged when every pose is left-multiplied by one rigid transform G, so g is invariant under
frame relabeling. A *first token* (t - n < 0: no previous token in its sequence) has zero pose
increments and dt = 0; a row is all zeros where ``valid[t]`` is false, and its four pose
increments are zero where ``valid[t - n]`` is false. With n = 8 and 0.05 s control steps a
token's dt is 0.4 s (g[4] = log 9); with n = 1 these are the per-step increments.

``rel14`` -- relative geometry (14), Table 1, of frame t itself (no interval)::

    [0:3]   p(X_t)  object position in the EE frame
    [3:6]   p(Y_t)  goal position in the EE frame
    [6:9]   R_ee^T z_obj   object z-axis in the EE frame
    [9:12]  R_ee^T z_goal  goal z-axis in the EE frame
    [12:14] (cos, sin) of the object's yaw relative to the goal: the object's x-axis in the goal
            frame, projected on the goal's xy plane and normalised ((1, 0) if parallel to z)

All 14 depend only on relative poses (invariant under a common rigid transform); rows where
``valid`` is false are zero.

``clock`` -- clock channels (6) for the b1 control; no geometry. With ``s_t`` the control steps
since the last event (or since t = 0) and ``H = CLOCK_HORIZON_STEPS`` (220, the paper's rollout
limit; a constant of the features, so training and evaluation agree whatever a profile's step
limit)::

    [0] log(1 + s_t) / log(1 + H)     local: time since last gripper event
    [1] sin(2 pi s_t / 40)            local: phase within the current segment (period 2 s)
    [2] cos(2 pi s_t / 40)
    [3] t / H                         global: episode progress
    [4] sin(2 pi t / H)               global phase
    [5] cos(2 pi t / H)

The clock counts control steps, not tokens, at every interval: its channels mean physical time
(time since the last gripper event, progress through the paper's 220-step horizon), and counting
control steps keeps that meaning the same for every phase p and every n (a token count would
make "20 tokens" 1 s at n = 1 and 8 s at n = 8, and tell the phases' tokens of one frame apart).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from geocond.actions import GRIPPER, gripper_events, previous_actions
from geocond.geometry import POSE, POSE_DIM, quat_to_mat, rotate_rows, rotation_angle

TRANS_SCALE_M = 0.5
DT_SCALE_S = 0.05
CONTROL_DT_S = 0.05
CLOCK_HORIZON_STEPS = 220  # H of the clock channels (see above)
LOCAL_PERIOD_STEPS = 40


def prev_gripper_commands(actions: np.ndarray) -> np.ndarray:
    """``gripper_cmd[t] = actions[t-1, 6]`` (the no-op's at t = 0): the causal gripper command."""
    return np.asarray(previous_actions(np.asarray(actions, dtype=np.float64))[:, GRIPPER], dtype=np.float64)


class EpisodeFrames:
    """One episode's feature inputs, frame by frame (amortised O(1) per appended frame).

    ``events[t]`` and ``since_event[t]`` (control steps since the last event, 0 at t = 0 and at
    an event) are kept as frames arrive, so no family needs to look further back than the
    previous token's frame (``interval`` frames).
    """

    def __init__(self, capacity: int = 256):
        self._n = 0
        self._poses = np.zeros((capacity, POSE_DIM))
        self._cmd = np.zeros(capacity)
        self._valid = np.zeros(capacity, dtype=bool)
        self._dt = np.zeros(capacity)
        self._events = np.zeros(capacity, dtype=bool)
        self._since = np.zeros(capacity, dtype=np.int64)

    @classmethod
    def from_arrays(cls, poses, gripper_cmd, valid=None, dt=CONTROL_DT_S) -> "EpisodeFrames":
        """A whole episode: (T, 21) poses, (T,) gripper commands, optional (T,) valid mask, and
        a scalar time step or (T,) per-frame ones (the first is ignored: dt_0 = 0)."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM)
        n = len(poses)
        cmd = np.asarray(gripper_cmd, dtype=np.float64).reshape(-1)
        valid = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).reshape(-1)
        steps = np.full(n, float(dt)) if np.ndim(dt) == 0 else np.asarray(dt, dtype=np.float64).reshape(-1)
        for name, arr in (("gripper_cmd", cmd), ("valid", valid), ("dt", steps)):
            if len(arr) != n:
                raise ValueError(f"{name}: expected {n} entries (one per pose row), got {len(arr)}")
        frames = cls(capacity=max(n, 1))
        for t in range(n):
            frames.append(poses[t], cmd[t], bool(valid[t]), float(steps[t]))
        return frames

    def __len__(self) -> int:
        return self._n

    def append(self, poses_t, gripper_cmd_t: float, valid_t: bool = True, dt: float = CONTROL_DT_S) -> None:
        t = self._n
        if t == len(self._poses):
            for name in ("_poses", "_cmd", "_valid", "_dt", "_events", "_since"):
                old = getattr(self, name)
                setattr(self, name, np.concatenate([old, np.zeros_like(old)]))
        self._poses[t] = np.asarray(poses_t, dtype=np.float64).reshape(POSE_DIM)
        self._cmd[t] = float(gripper_cmd_t)
        self._valid[t] = bool(valid_t)
        self._dt[t] = 0.0 if t == 0 else float(dt)
        event = bool(gripper_events(self._cmd[max(t - 1, 0) : t + 1])[-1]) if t > 0 else False
        self._events[t] = event
        self._since[t] = 0 if (t == 0 or event) else self._since[t - 1] + 1
        self._n = t + 1

    @property
    def poses(self) -> np.ndarray:
        return self._poses[: self._n]

    @property
    def valid(self) -> np.ndarray:
        return self._valid[: self._n]

    @property
    def dt(self) -> np.ndarray:
        return self._dt[: self._n]

    @property
    def events(self) -> np.ndarray:
        return self._events[: self._n]

    @property
    def since_event(self) -> np.ndarray:
        return self._since[: self._n]

    def elapsed(self, rows: np.ndarray, interval: int) -> np.ndarray:
        """Time since frame t - interval for each row t: dt[t] + dt[t-1] + ... + dt[t-interval+1],
        summed in that order (so interval 1 gives dt[t] itself); 0 where t - interval < 0."""
        rows, n = np.asarray(rows, dtype=np.int64), _interval(interval)
        dt = self.dt
        total = dt[rows].copy()
        for k in range(1, n):
            total = total + dt[np.maximum(rows - k, 0)]
        total[rows - n < 0] = 0.0
        return total

    def event_since(self, rows: np.ndarray, interval: int) -> np.ndarray:
        """Whether a gripper event happened at a frame in (t - interval, t], for each row t."""
        rows, n = np.asarray(rows, dtype=np.int64), _interval(interval)
        events = self.events
        out = events[rows].copy()
        for k in range(1, n):
            out |= (rows - k >= 0) & events[np.maximum(rows - k, 0)]
        return out


def _interval(interval) -> int:
    n = int(interval)
    if n != interval or n < 1:
        raise ValueError(f"interval: {interval!r}; expected a whole number of control steps >= 1")
    return n


def relative_poses(poses: np.ndarray):
    """Object and goal poses in the EE frame: (p_obj_rel, R_obj_rel, p_goal_rel, R_goal_rel)."""
    s = POSE.split(poses)
    r_ee_t = np.swapaxes(quat_to_mat(s["ee_quat"]), -1, -2)
    out = []
    for body in ("obj", "goal"):
        out += [rotate_rows(s[f"{body}_pos"] - s["ee_pos"], r_ee_t), r_ee_t @ quat_to_mat(s[f"{body}_quat"])]
    return out


def _yaw_cos_sin(r_goal_rel: np.ndarray, r_obj_rel: np.ndarray) -> np.ndarray:
    x_in_goal = np.einsum("...ji,...j->...i", r_goal_rel, r_obj_rel[..., :, 0])
    xy = x_in_goal[..., :2]
    norm = np.linalg.norm(xy, axis=-1, keepdims=True)
    safe = norm > 1e-9
    out = np.where(safe, xy / np.where(safe, norm, 1.0), 0.0)
    out[..., 0] = np.where(safe[..., 0], out[..., 0], 1.0)
    return out


# ---------------------------------------------------------------------------------------
# The families
# ---------------------------------------------------------------------------------------
def increments_g(frames: EpisodeFrames, rows: np.ndarray, interval: int = 1) -> np.ndarray:
    """(len(rows), 6) invariant increments g_t since frame t - ``interval`` (module docstring)."""
    rows, n = np.asarray(rows, dtype=np.int64), _interval(interval)
    g = np.zeros((len(rows), 6))
    if len(rows) == 0:
        return g
    prev = np.maximum(rows - n, 0)
    valid = frames.valid
    both = relative_poses(frames.poses[np.concatenate([rows, prev])])  # one call: rows, then their previous
    po, ro, pg, rg = (x[: len(rows)] for x in both)
    po0, ro0, pg0, rg0 = (x[len(rows):] for x in both)
    g[:, 0] = np.linalg.norm(po - po0, axis=-1) / TRANS_SCALE_M
    g[:, 1] = np.linalg.norm(pg - pg0, axis=-1) / TRANS_SCALE_M
    g[:, 2] = rotation_angle(np.swapaxes(ro0, -1, -2) @ ro) / np.pi
    g[:, 3] = rotation_angle(np.swapaxes(rg0, -1, -2) @ rg) / np.pi
    prev_ok = (rows - n >= 0) & valid[rows] & valid[prev]
    g[~prev_ok, 0:4] = 0.0
    g[:, 4] = np.log1p(frames.elapsed(rows, n) / DT_SCALE_S)
    g[:, 5] = frames.event_since(rows, n).astype(np.float64)
    g[~valid[rows]] = 0.0
    return g


def relative_geometry_of(poses: np.ndarray) -> np.ndarray:
    """(T, 14) relative geometry of pose rows (module docstring), valid or not."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM)
    out = np.zeros((len(poses), 14))
    if len(poses) == 0:
        return out
    po, ro, pg, rg = relative_poses(poses)
    out[:, 0:3] = po
    out[:, 3:6] = pg
    out[:, 6:9] = ro[..., :, 2]
    out[:, 9:12] = rg[..., :, 2]
    out[:, 12:14] = _yaw_cos_sin(rg, ro)
    return out


def relative_geometry(frames: EpisodeFrames, rows: np.ndarray, interval: int = 1) -> np.ndarray:
    """(len(rows), 14) relative geometry of each row's own frame (``interval`` unused); zero
    where the frame is not valid."""
    rows = np.asarray(rows, dtype=np.int64)
    out = relative_geometry_of(frames.poses[rows])
    out[~frames.valid[rows]] = 0.0
    return out


def clock_channels(frames: EpisodeFrames, rows: np.ndarray, interval: int = 1) -> np.ndarray:
    """(len(rows), 6) clock channels: three local, three global, in control steps at every
    ``interval`` (unused; module docstring)."""
    h = float(CLOCK_HORIZON_STEPS)
    since = frames.since_event
    out = np.zeros((len(rows), 6))
    for i, t in enumerate(np.asarray(rows, dtype=np.int64)):
        # Scalar maths row by row: NumPy's vectorised sin/cos may round differently.
        s = int(since[t])
        ph_l = 2 * np.pi * s / LOCAL_PERIOD_STEPS
        ph_g = 2 * np.pi * int(t) / h
        out[i] = [np.log1p(s) / np.log1p(h), np.sin(ph_l), np.cos(ph_l), int(t) / h, np.sin(ph_g), np.cos(ph_g)]
    return out


@dataclass(frozen=True)
class FeatureFamily:
    """One feature family: its name, width and function ``fn(frames, rows, interval)``."""

    name: str
    width: int
    description: str
    fn: Callable[[EpisodeFrames, np.ndarray, int], np.ndarray]


FEATURE_FAMILIES: dict[str, FeatureFamily] = {
    f.name: f
    for f in (
        FeatureFamily("g", 6, "invariant increments g_t (Sec. 2, gate conditioning)", increments_g),
        FeatureFamily("rel14", 14, "relative geometry (Table 1 caption)", relative_geometry),
        FeatureFamily("clock", 6, "three local + three global clock channels (b1)", clock_channels),
    )
}
FEATURE_DIMS: dict[str, int] = {name: f.width for name, f in FEATURE_FAMILIES.items()}


def compute_features(poses, gripper_cmd, valid=None, dt=CONTROL_DT_S, interval: int = 1) -> dict[str, np.ndarray]:
    """Every family for a whole episode, each row t as the token of a policy with frames
    ``interval`` control steps apart would read it at frame t:
    ``{"g": (T, 6), "rel14": (T, 14), "clock": (T, 6)}``."""
    n = _interval(interval)
    frames = EpisodeFrames.from_arrays(poses, gripper_cmd, valid, dt)
    rows = np.arange(len(frames))
    return {name: f.fn(frames, rows, n) for name, f in FEATURE_FAMILIES.items()}


class OnlineFeatures:
    """The same families during a rollout, one frame at a time, for a policy whose frames are
    ``interval`` control steps apart: ``reset()`` at episode start, then per control frame
    ``append(poses_t, gripper_cmd_t, valid_t)`` (a frame the policy does not read) or ``update``
    (the same, and the families of this frame: a query), with ``gripper_cmd_t`` the gripper entry
    of the action executed just before this frame (-1 at t = 0). Every frame must be appended:
    the window of the next query's features spans them."""

    def __init__(self, interval: int = 1):
        self.interval = _interval(interval)
        self.reset()

    def reset(self) -> None:
        self.frames = EpisodeFrames()

    def append(self, poses_t, gripper_cmd_t: float, valid_t: bool = True, dt: float = CONTROL_DT_S) -> None:
        self.frames.append(poses_t, gripper_cmd_t, valid_t, dt)

    def update(self, poses_t, gripper_cmd_t: float, valid_t: bool = True, dt: float = CONTROL_DT_S) -> dict:
        self.append(poses_t, gripper_cmd_t, valid_t, dt)
        row = np.array([len(self.frames) - 1])
        return {name: f.fn(self.frames, row, self.interval)[0] for name, f in FEATURE_FAMILIES.items()}


def shuffle_valid(features: np.ndarray, valid, rng: np.random.Generator) -> np.ndarray:
    """Permute the rows of ``features`` over the valid timesteps of one episode (f0-shuffled);
    invalid rows stay in place (and stay zero)."""
    f = np.array(features, copy=True)
    idx = np.flatnonzero(np.asarray(valid, dtype=bool).reshape(-1))
    f[idx] = f[rng.permutation(idx)]
    return f
