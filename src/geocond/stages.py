"""Per-episode stage decomposition (reach, grasp, transport, place) and min EE-object distance.

:data:`STAGES` names them in order; the episode record (:mod:`geocond.records`) stores one boolean
field each. The tracker reads plain observations (positions, gripper joints, success), no simulator.

Definitions (thresholds in :class:`StageThresholds`, evaluated on every observation):

* **reach**: the EE (grip site) came within ``reach_dist_m`` (default 5 cm, 3-D) of the
  manipulated object's body origin. The bowl's origin is its centre; the rim grasp is taken
  ~4.5 cm from it, so 5 cm means "the gripper is at the rim".
* **grasp**: after reach, the gripper is closed on the object -- finger opening
  (``gripper_qpos[0] - gripper_qpos[1]``) below ``closed_width_m`` (fully open ~0.078 m,
  fully closed on nothing ~0.0) but above ``empty_width_m`` (so it is not closed on air) --
  while the object is lifted more than ``lift_m`` (default 3 cm) above its height at the
  first observation and within ``hold_dist_m`` of the EE.
* **transport**: after grasp, the still-grasped (lifted, near EE) object is within
  ``transport_xy_m`` (default 10 cm) horizontally of the goal object's origin.
* **place**: the task's success predicate (``obs.success``) became true.

Stages are latched (once true, stay true) and made monotone in ``result()``:
place => transport => grasp => reach (a later stage implies the earlier ones even if the
earlier threshold was never met, e.g. a success reached by pushing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STAGES = ("reach", "grasp", "transport", "place")


@dataclass(frozen=True)
class StageThresholds:
    reach_dist_m: float = 0.05
    closed_width_m: float = 0.07
    empty_width_m: float = 0.004
    lift_m: float = 0.03
    hold_dist_m: float = 0.10
    transport_xy_m: float = 0.10


class StageTracker:
    """Feed every observation of one episode with ``update(obs)``; read ``result()``."""

    def __init__(self, thresholds: StageThresholds | None = None):
        self.th = thresholds or StageThresholds()
        self.reach = self.grasp = self.transport = self.place = False
        self.min_ee_obj_dist = float("inf")
        self._z0: float | None = None

    def update(self, obs) -> None:
        th = self.th
        ee = np.asarray(obs.ee_pos, dtype=float)
        obj = np.asarray(obs.obj_pos, dtype=float)
        goal = np.asarray(obs.goal_pos, dtype=float)
        if self._z0 is None:
            self._z0 = float(obj[2])
        dist = float(np.linalg.norm(ee - obj))
        self.min_ee_obj_dist = min(self.min_ee_obj_dist, dist)
        if dist < th.reach_dist_m:
            self.reach = True
        q = np.asarray(obs.gripper_qpos, dtype=float)
        width = float(q[0] - q[1]) if q.size >= 2 else float(abs(q[0]) * 2)
        holding = (
            th.empty_width_m < width < th.closed_width_m
            and obj[2] - self._z0 > th.lift_m
            and dist < th.hold_dist_m
        )
        if self.reach and holding:
            self.grasp = True
        if self.grasp and holding and float(np.linalg.norm(obj[:2] - goal[:2])) < th.transport_xy_m:
            self.transport = True
        if bool(obs.success):
            self.place = True

    def result(self) -> dict:
        place = self.place
        transport = self.transport or place
        grasp = self.grasp or transport
        reach = self.reach or grasp
        return {**dict(zip(STAGES, map(bool, (reach, grasp, transport, place)))),
                "min_ee_obj_dist": float(self.min_ee_obj_dist)}
