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
TRANSLATION = slice(0, 3)
ROTATION = slice(3, 6)
GRIPPER = 6
# Holds the arm still with the gripper open: what settles a reset scene, and the "previous action"
# a policy sees before its first step (training and rollouts alike).
NOOP_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)


def previous_actions(actions: np.ndarray) -> np.ndarray:
    """The action executed before each step of an episode; the no-op before the first."""
    actions = np.asarray(actions)
    return np.concatenate([NOOP_ACTION[None, : actions.shape[1]].astype(actions.dtype), actions[:-1]], axis=0)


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
    r_t = np.swapaxes(np.asarray(rotation, dtype=np.float64), -1, -2)
    for part in (TRANSLATION, ROTATION):
        a[..., part] = (a[..., None, part] @ r_t)[..., 0, :]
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
