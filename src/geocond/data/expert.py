"""Waypoint scripted expert on privileged poses (LIBERO-Spatial: pick the black bowl, place it
on the plate).

The expert reads the true EE, bowl and plate poses from each :class:`Observation` and drives the
OSC_POSE controller (7-d action in [-1, 1]; 0.05 m and 0.5 rad per unit) proportionally towards
a sequence of waypoints:

1. ``hover``: the grasp point ``bowl centre + rim_offset * u`` at ``hover_m`` above the bowl,
   gripper open; ``u`` is a horizontal unit vector and the gripper is yawed so that the
   fingers close along ``u``, i.e. across the rim wall;
2. ``descend`` to ``grasp_z_m`` above the bowl origin (slower); a descent that stalls more than
   ``blocked_m`` above that height (a finger resting on an obstacle, e.g. the cabinet top in
   task 4 for some seeded cabinet placements) ``rise``s and retries at the opposite rim
   (``-u``), once;
3. ``close`` for ``close_steps`` steps;
4. ``lift`` by ``lift_m`` (15 cm);
5. ``carry``: move so that the bowl centre is over the plate centre (the EE-bowl offset measured
   after lifting is kept);
6. ``lower`` to ``place_z_m`` above the plate, 7. ``release``, 8. ``retreat`` upward.

Per-task parameters (:data:`TASK_PARAMS`): task 4 (bowl in the cabinet's top drawer) grasps
with the gripper yawed 90 degrees (fingers close along world x, the approach clears the drawer
walls), 2.5 cm deeper, and moves more slowly while the bowl is in or near the drawer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geocond.data.hdf5 import DEMO_LAYOUTS, Demo, write_demos
from geocond.errors import InputError
from geocond.geometry import mat_to_quat, quat_to_axisangle, quat_to_mat, rot_z
from geocond.sim.configuration import SimConfig
from geocond.sim.env import LiberoTaskEnv

POS_SCALE_M = 0.05
ROT_SCALE_RAD = 0.5


@dataclass(frozen=True)
class ExpertParams:
    rim_offset_m: float = 0.045
    offset_dir: tuple[float, float] = (0.0, 1.0)  # u, world xy; fingers close along u
    yaw_deg: float = 0.0  # EE yaw added to the reset orientation (fingers along u)
    hover_m: float = 0.12
    grasp_z_m: float = 0.03  # grip-site height above the bowl origin at grasp
    lift_m: float = 0.15
    place_z_m: float = 0.10  # grip-site height above the plate origin at release
    close_steps: int = 12
    release_steps: int = 8
    speed: float = 1.0  # max |action| for translation
    slow_speed: float = 0.5  # descend / lower / lift-out speed
    gain: float = 3.0
    tol_m: float = 0.01
    max_phase_steps: int = 80
    stall_steps: int = 6
    stall_m: float = 0.002
    carry_speed: float | None = None  # default: speed
    blocked_m: float = 0.04  # a descent stalled this far above the grasp height is "blocked"
    max_retries: int = 1


TASK_PARAMS: dict[int, ExpertParams] = {
    0: ExpertParams(),
    8: ExpertParams(),
    4: ExpertParams(offset_dir=(1.0, 0.0), yaw_deg=90.0, grasp_z_m=0.005, hover_m=0.08, speed=0.8,
                    slow_speed=0.4, carry_speed=1.0),
}


class WaypointExpert:
    def __init__(self, task_id: int, params: ExpertParams | None = None):
        self.task_id = int(task_id)
        self.p = params or TASK_PARAMS.get(self.task_id, ExpertParams())
        self.reset()

    def reset(self) -> None:
        self.phase = "hover"
        self.k = 0  # steps in current phase
        self._hist = []
        self.side = 1.0  # flips to grasp the opposite rim after a blocked descent
        self.retries = 0
        self.R_target = None
        self.grip = -1.0
        self.hold_offset = None
        self.lift_z = None
        self.obj_z0 = None

    def _next(self, phase: str) -> None:
        self.phase, self.k = phase, 0
        self._hist = []

    def _stalled(self, ee) -> bool:
        """True when the EE moved less than ``stall_m`` over the last ``stall_steps`` steps."""
        self._hist.append(np.array(ee))
        n = self.p.stall_steps
        return len(self._hist) > n and np.linalg.norm(self._hist[-1] - self._hist[-1 - n]) < self.p.stall_m

    def _move(self, ee, target, speed) -> np.ndarray:
        d = (np.asarray(target) - ee) / POS_SCALE_M * self.p.gain
        n = np.max(np.abs(d))
        return d * (speed / n) if n > speed else d

    def _rot(self, ee_quat) -> np.ndarray:
        R = quat_to_mat(ee_quat)
        err = quat_to_axisangle(mat_to_quat(self.R_target @ R.T))
        return np.clip(err / ROT_SCALE_RAD, -1.0, 1.0)

    def act(self, obs) -> np.ndarray:
        p = self.p
        ee = np.asarray(obs.ee_pos)
        obj = np.asarray(obs.obj_pos)
        goal = np.asarray(obs.goal_pos)
        if self.R_target is None:
            self.R_target = rot_z(np.deg2rad(p.yaw_deg)) @ quat_to_mat(obs.ee_quat)
            self.obj_z0 = float(obj[2])
        u = self.side * np.array([*p.offset_dir, 0.0])
        u /= np.linalg.norm(u)
        grasp = obj + p.rim_offset_m * u
        self.k += 1
        move = np.zeros(3)
        ph = self.phase
        if ph == "hover":
            tgt = np.array([grasp[0], grasp[1], self.obj_z0 + p.hover_m])
            move = self._move(ee, tgt, p.speed)
            if np.linalg.norm(tgt - ee) < p.tol_m or self.k > p.max_phase_steps:
                self._next("descend")
        elif ph == "descend":
            tgt = np.array([grasp[0], grasp[1], obj[2] + p.grasp_z_m])
            move = self._move(ee, tgt, p.slow_speed)
            stalled = self._stalled(ee)
            if stalled and ee[2] - tgt[2] > p.blocked_m and self.retries < p.max_retries:
                # blocked above the rim (e.g. a finger on the cabinet top): rise, try the other rim
                self.retries += 1
                self.side = -self.side
                self._next("rise")
            elif np.linalg.norm(tgt - ee) < 0.006 or self.k > p.max_phase_steps or stalled:
                self._next("close")
        elif ph == "rise":
            tgt = np.array([ee[0], ee[1], self.obj_z0 + p.hover_m + 0.04])
            move = self._move(ee, tgt, p.slow_speed)
            if abs(tgt[2] - ee[2]) < p.tol_m or self.k > 30:
                self._next("hover")
        elif ph == "close":
            self.grip = 1.0
            if self.k >= p.close_steps:
                self._next("lift")
                self.lift_z = float(ee[2] + p.lift_m)
        elif ph == "lift":
            tgt = np.array([ee[0], ee[1], self.lift_z])
            move = self._move(ee, tgt, p.slow_speed)
            if ee[2] > self.lift_z - p.tol_m or self.k > p.max_phase_steps or self._stalled(ee):
                self.hold_offset = ee - obj
                self._next("carry")
        elif ph == "carry":
            tgt = np.array([goal[0] + self.hold_offset[0], goal[1] + self.hold_offset[1], self.lift_z])
            move = self._move(ee, tgt, p.carry_speed or p.speed)
            if np.linalg.norm((obj - goal)[:2]) < 0.008 or self.k > p.max_phase_steps or self._stalled(ee):
                self._next("lower")
        elif ph == "lower":
            tgt = np.array([goal[0] + self.hold_offset[0], goal[1] + self.hold_offset[1],
                            goal[2] + p.place_z_m])
            far = ee[2] - tgt[2] > 0.05
            move = self._move(ee, tgt, (p.carry_speed or p.speed) if far else p.slow_speed)
            if abs(ee[2] - tgt[2]) < p.tol_m or self.k > p.max_phase_steps or self._stalled(ee):
                self._next("release")
        elif ph == "release":
            self.grip = -1.0
            if self.k >= p.release_steps:
                self._next("retreat")
        elif ph == "retreat":
            tgt = np.array([ee[0], ee[1], goal[2] + p.place_z_m + 0.08])
            move = self._move(ee, tgt, p.slow_speed)
            if self.k > 15:
                self._next("done")
        a = np.zeros(7)
        a[:3] = move
        a[3:6] = self._rot(obs.ee_quat)
        a[6] = self.grip
        return np.clip(a, -1.0, 1.0)

    @property
    def done(self) -> bool:
        return self.phase == "done"


@dataclass
class Rollout:
    """A recorded expert episode; frame t is the observation before actions[t]."""

    success: bool
    actions: np.ndarray
    states: np.ndarray
    observations: list
    steps: int


def run_expert(env, init_state_id: int, seed: int = 0, params: ExpertParams | None = None,
               max_steps: int | None = None, extra_success_steps: int = 0) -> Rollout:
    """Roll the expert out in ``env`` from ``init_state_id``; stops at success (after
    ``extra_success_steps`` more expert steps), when the expert is done, or at ``max_steps``."""
    expert = WaypointExpert(env.task_id, params)
    obs = env.reset(init_state_id, seed)
    max_steps = env.cfg.max_steps if max_steps is None else max_steps
    acts, states, obs_list = [], [], []
    success_at = None
    for _ in range(max_steps):
        a = expert.act(obs)
        states.append(env.get_state())
        obs_list.append(obs)
        acts.append(a)
        obs = env.step(a)
        if obs.success and success_at is None and expert.phase in ("release", "retreat", "done"):
            success_at = env.t
        if success_at is not None and (env.t - success_at >= extra_success_steps or expert.done):
            break
        if expert.done:
            break
    return Rollout(
        success=bool(obs.success),
        actions=np.asarray(acts, dtype=np.float64).reshape(-1, 7),
        states=np.asarray(states, dtype=np.float64),
        observations=obs_list,
        steps=len(acts),
    )


def rollout_to_demo(env, r: Rollout, init_state_id: int, seed: int):
    """A :class:`geocond.data.hdf5.Demo` from an expert rollout."""
    obs = r.observations
    ee_pos = np.stack([o.ee_pos for o in obs])
    ee_ori = quat_to_axisangle(np.stack([o.ee_quat for o in obs]))
    grip = np.stack([o.gripper_qpos for o in obs])
    joints = np.stack([o.joint_qpos for o in obs])
    images = {k: np.stack([o.images[k] for o in obs]) for k in (obs[0].images if obs else {})}
    return Demo(
        actions=r.actions,
        states=r.states,
        rewards=None,
        dones=None,
        obs={"ee_pos": ee_pos, "ee_ori": ee_ori, "ee_states": np.hstack([ee_pos, ee_ori]),
             "gripper_states": grip, "joint_states": joints},
        images=images,
        robot_states=np.hstack([grip, ee_pos, np.stack([o.ee_quat for o in obs])]),
        poses=np.stack([o.poses() for o in obs]),
        init_state=r.states[0] if len(r.states) else None,
        init_state_id=int(init_state_id),
        seed=int(seed),
        model_file=env.model_xml(),
    )


def collect_demos(task_id: int, n: int, out, camera_size: int = 128, seed: int = 0,
                  max_steps: int = 220, log=None, layout: str = "geocond") -> tuple[int, int]:
    """Write ``n`` successful expert demos of ``task_id`` to ``out``, trying init states
    0, 1, 2, ... in order (episode seed = ``seed + init_state_id``); returns (successes, attempts).
    ``camera_size=0`` stores no images. ``layout="official"`` writes the file as LIBERO's official
    demos are (:data:`geocond.data.hdf5.DEMO_LAYOUTS`): no init-state ids, seeds or poses of ours."""
    import sys


    if layout not in DEMO_LAYOUTS:  # before the simulator starts
        raise InputError(f"demos: layout {layout!r}; expected one of {', '.join(DEMO_LAYOUTS)}")
    log = log or sys.stderr
    cams = ("agentview", "robot0_eye_in_hand") if camera_size > 0 else ()
    env = LiberoTaskEnv(task_id, SimConfig(camera_size=max(camera_size, 1), cameras=cams, max_steps=max_steps))
    demos, attempts = [], 0
    try:
        for init_id in range(env.n_init_states):
            if len(demos) >= n:
                break
            attempts += 1
            r = run_expert(env, init_id, seed + init_id)
            print(f"demos: task {task_id} init state {init_id}: "
                  f"{'success' if r.success else 'failure'} in {r.steps} steps "
                  f"({len(demos) + int(r.success)}/{n} kept)", file=log, flush=True)
            if r.success:
                demos.append(rollout_to_demo(env, r, init_id, seed + init_id))
        if len(demos) < n:
            raise InputError(
                f"task {task_id}: only {len(demos)} of {n} requested demos succeeded after trying all "
                f"{env.n_init_states} initial states (--n asks for too many)"
            )
        write_demos(out, demos, task_id=task_id, instruction=env.instruction,
                    problem_name=env.problem_name,
                    bddl_file_name=env.bddl_file, n_init_states=env.n_init_states,
                    camera_size=camera_size or None, layout=layout,
                    env_kwargs={k: v for k, v in env.env_kwargs.items() if isinstance(v, (int, float, str, bool))})
    finally:
        env.close()
    return len(demos), attempts


__all__ = ["ExpertParams", "TASK_PARAMS", "WaypointExpert", "Rollout", "run_expert", "rollout_to_demo", "collect_demos"]
