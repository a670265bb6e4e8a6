"""The 7-d OSC_POSE action: its layout, the no-op, previous actions, gripper events, action frames.

Layout: translation delta (3), rotation-vector delta (3), gripper command (1: -1 opens, +1
closes), each in [-1, 1] (0.05 m and 0.5 rad per unit at 20 Hz).

**Gripper event** (one definition, used by the features' event flag and clock and by the trainer's
event-proximity weighting): step t >= 1 of a command sequence is an event when the sign of its
gripper command differs from step t-1's; a zero command counts as "open" (-1).

**Action frames.** A policy acts either in the frame it observes (``world``: the world frame, or
the relabeled frame of the frame diagnostic) or in the EE's frame (``ee``). Changing an action's
frame rotates its translation and rotation vector and leaves the gripper alone:
:func:`rotate_action` is that one operation, shared by the frame relabeling
(:class:`geocond.sim.frame.FrameRelabel`) and the action frames here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from geocond.geometry import quat_to_mat

ACTION_DIM = 7
CHUNK = 8  # K: actions a policy predicts per query (Sec. 2, "action chunking (K=8)")


def open_loop_problem(chunk: int, open_loop_steps: int) -> str | None:
    """Why ``open_loop_steps`` is not in 1..chunk (a policy cannot execute actions it did not
    predict), or None."""
    if 1 <= int(open_loop_steps) <= int(chunk):
        return None
    return f"{open_loop_steps}; expected 1..chunk ({chunk}): a policy executes at most the actions it predicts"
TRANSLATION = slice(0, 3)
ROTATION = slice(3, 6)
GRIPPER = 6
# Holds the arm still with the gripper open: what settles a reset scene, and the "previous action"
# a policy sees before its first step (training and rollouts alike).
NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)


def previous_actions(actions: np.ndarray, steps: int = 1) -> np.ndarray:
    """(T, steps * 7): for each step t of an episode, the ``steps`` actions executed before it,
    oldest first and the most recent (t-1) last. Before the episode starts the history is padded
    with the no-op (zero motion, gripper open: what the reset's settling executed).

    Training calls it on a demonstration's actions; rollouts call it on the actions executed so far
    (:class:`ActionHistory`), so both see the same rows."""
    actions = np.asarray(actions)
    T, width = actions.shape
    if steps < 0:
        raise ValueError(f"previous actions: steps must be >= 0, got {steps}")
    padded = np.concatenate([np.repeat(NOOP_ACTION[None, :width].astype(actions.dtype), steps, axis=0), actions])
    # row t holds padded[t : t + steps] = actions t-steps .. t-1
    return np.concatenate([padded[k: k + T] for k in range(steps)], axis=1) if steps else np.zeros((T, 0), actions.dtype)


class ActionHistory:
    """The executed actions of the episode so far, as the policy's ``prev_action`` input of the next
    step: :func:`previous_actions` of that episode, its newest row."""

    def __init__(self, steps: int):
        self.steps = int(steps)
        self._executed: list[np.ndarray] = []

    def append(self, executed: np.ndarray) -> None:
        self._executed.append(np.asarray(executed, dtype=np.float64).reshape(ACTION_DIM))

    @property
    def executed(self) -> np.ndarray:
        """(t, 7): the executed actions so far, oldest first."""
        return np.array(self._executed, dtype=np.float64).reshape(-1, ACTION_DIM)

    def next_input(self) -> np.ndarray:
        """(steps * 7,) for the step about to be taken."""
        recent = self._executed[-self.steps:] if self.steps else []
        # the row of a virtual next step, so the padding and order are previous_actions' own
        rows = np.array(recent + [np.zeros(ACTION_DIM)], dtype=np.float64).reshape(-1, ACTION_DIM)
        return previous_actions(rows, self.steps)[-1]


def executed_action(action) -> np.ndarray:
    """What the simulator executes for a commanded action: each entry clipped to [-1, 1] (the OSC
    controller's input range) and the gripper as its sign (robosuite's Panda gripper moves by
    ``sign(command)``; 0 holds it). Demonstrations consist of such actions; rollouts feed this back."""
    a = np.clip(np.asarray(action, dtype=np.float64).reshape(ACTION_DIM), -1.0, 1.0)
    a[GRIPPER] = np.sign(a[GRIPPER])
    return a


def gripper_sign(commands) -> np.ndarray:
    """+1 (close) or -1 (open) per gripper command; zero counts as open."""
    c = np.sign(np.asarray(commands, dtype=np.float64))
    return np.where(c == 0, -1.0, c)


def gripper_events(commands) -> np.ndarray:
    """(T,) bool: True at steps t >= 1 whose gripper sign differs from step t-1's."""
    sign = gripper_sign(commands)
    events = np.zeros(len(sign), dtype=bool)
    events[1:] = sign[1:] != sign[:-1]
    return events


def rotate_action(actions, rotation) -> np.ndarray:
    """Actions (..., 7) with translation and rotation vector mapped by ``rotation`` (..., 3, 3)
    or one (3, 3): ``R v``; the gripper entry unchanged."""
    a = np.array(actions, dtype=np.float64, copy=True)
    r = np.asarray(rotation, dtype=np.float64)
    for part in (TRANSLATION, ROTATION):
        v = a[..., part]
        # elementwise sums in a fixed order, not matmul: one row rotated alone (a rollout step) and
        # inside a batch (a training episode) round identically
        a[..., part] = r[..., :, 0] * v[..., None, 0] + r[..., :, 1] * v[..., None, 1] + r[..., :, 2] * v[..., None, 2]
    return a


@dataclass(frozen=True)
class ActionFrame:
    """The frame a policy's actions live in. ``rotation(ee_quat)`` maps policy-frame vectors to the
    observed frame (None: the observed frame itself)."""

    name: str
    rotation: Callable[[np.ndarray], np.ndarray] | None

    def to_observed(self, actions, ee_quat) -> np.ndarray:
        """Policy-frame actions (..., 7) -> the frame the EE orientation ``ee_quat`` (..., 4) is in."""
        if self.rotation is None:
            return np.array(actions, dtype=np.float64, copy=True)
        return rotate_action(actions, self.rotation(ee_quat))

    def to_policy(self, actions, ee_quat) -> np.ndarray:
        """Inverse of :meth:`to_observed`."""
        if self.rotation is None:
            return np.array(actions, dtype=np.float64, copy=True)
        return rotate_action(actions, np.swapaxes(self.rotation(ee_quat), -1, -2))


ACTION_FRAMES: dict[str, ActionFrame] = {
    "world": ActionFrame("world", None),
    "ee": ActionFrame("ee", quat_to_mat),
}
