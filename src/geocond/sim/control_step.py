"""robosuite 1.4's control step (OSC_POSE arm, Panda gripper) without its redundant work, bit-identical.

robosuite's ``env.step`` runs ``control_timestep / model_timestep`` (25) substeps; each calls
``mj_forward`` in ``env.step``, again in the controller's ``update``, then ``mj_step``, which
computes the forward dynamics a third time; around them run the robot classes' Python and every
observable's update. :class:`SplitStep` instead runs MuJoCo's split step per substep:

* ``mj_step1`` computes the position- and velocity-dependent quantities (kinematics, site
  Jacobian, mass matrix, bias forces) the controller reads;
* then what robosuite's controller, robot and gripper compute from them, with robosuite's own
  arithmetic in its order and its memory layouts, written to ``ctrl``: its numba functions
  (``opspace_matrices``, ``nullspace_torques``, ``orientation_error``) as they are; the products it
  takes in numpy (the end-effector velocities, the decoupled wrench, the joint torques) in numpy
  (numpy's BLAS and numba's, scipy's, may round a product differently, and BLAS rounds a product
  with a Fortran-ordered matrix differently from one with the same values in C order); the
  elementwise steps and copies in small numba loops (they round alike: no fused multiply-add
  without fastmath; compiled on first use, ~1 s, and cached beside this module); the goal from the
  controller's own ``set_goal``;
* ``mj_step2`` finishes the step (actuation, acceleration, constraints, Euler integration).

For the Euler integrator ``mj_step1`` + ``mj_step2`` is ``mj_step``, and ``mj_forward`` on an
unchanged state recomputes what it computed before, so the states (``qpos``, ``qvel``, ``act``,
``ctrl``, the warm start, the time) are bit-identical to robosuite's step
(``tests/sim/test_sim_control_step.py``). The controller, robot and gripper are left as robosuite
leaves them: the controller's goal and cached kinematics (``new_update`` included: after a reset
robosuite's first substep runs on the kinematics cached when the controller was built, and so does
this one), the gripper's incremental command, the robot's clipped torques, the environment's
``timestep``, ``cur_time`` and ``done``; then LIBERO's ``_post_process`` (visual-state sites) runs,
as its ``_post_action`` does. So either step can follow the other.

Not done (nothing in geocond reads them; :meth:`geocond.sim.env.LiberoTaskEnv.refresh` brings the
observables up to date): robosuite's observables and observation dict, the reward, the robot's
policy-step history buffers (``recent_qpos``, ``recent_ee_pose``, ...).

:func:`check_supported` refuses any other set-up (another controller or integrator, interpolators,
variable impedance, several robots) with the reason, rather than stepping it differently.
"""

from __future__ import annotations

import numba
import numpy as np

from geocond.errors import GeocondError, InputError
from geocond.sim.libero_setup import ensure_libero

ensure_libero()  # MUJOCO_GL (read when MuJoCo is imported) and LIBERO's config first
import mujoco  # noqa: E402
from robosuite.controllers.osc import OperationalSpaceController  # noqa: E402
from robosuite.models.grippers.panda_gripper import PandaGripper  # noqa: E402
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error  # noqa: E402


def check_supported(env) -> None:
    """Raise :class:`GeocondError` naming what differs from the set-up :class:`SplitStep`
    reproduces: one robot, OSC_POSE (fixed impedance, delta control, uncoupled, no
    interpolators), a :class:`PandaGripper`, the Euler integrator."""
    problems = []
    if len(env.robots) != 1:
        problems.append(f"{len(env.robots)} robots (expected 1)")
    else:
        robot = env.robots[0]
        c = robot.controller
        if type(c) is not OperationalSpaceController:
            problems.append(f"controller {type(c).__name__} (expected OperationalSpaceController)")
        else:
            for name, value, expected in (("impedance_mode", c.impedance_mode, "fixed"), ("use_ori", c.use_ori, True),
                                          ("use_delta", c.use_delta, True), ("uncoupling", c.uncoupling, True),
                                          ("interpolator_pos", c.interpolator_pos, None),
                                          ("interpolator_ori", c.interpolator_ori, None)):
                if value != expected:
                    problems.append(f"controller.{name} = {value!r} (expected {expected!r})")
        if type(robot.gripper) is not PandaGripper:
            problems.append(f"gripper {type(robot.gripper).__name__} (expected PandaGripper)")
    integrator = mujoco.mjtIntegrator(env.sim.model._model.opt.integrator)
    if integrator != mujoco.mjtIntegrator.mjINT_EULER:
        problems.append(f"integrator {integrator.name} (expected mjINT_EULER: mj_step1 + mj_step2 is mj_step "
                        "only for Euler)")
    if problems:
        raise GeocondError("geocond.sim.control_step reproduces robosuite's step only for its LIBERO set-up; "
                           "this environment has " + "; ".join(problems))


class _Binding:
    """The objects a control step works on, what it reads from the model (not the state), and the
    arrays it writes into; rebuilt when any of those objects changes (a hard reset or
    ``reset_from_xml_string`` builds a new model and data, every reset a new controller)."""

    def __init__(self, env):
        check_supported(env)
        sim = env.sim
        self.model, self.data = sim.model._model, sim.data._data
        self.robot = robot = env.robots[0]
        self.controller = c = robot.controller
        self.gripper = gripper = robot.gripper
        d = self.data
        # views into MjData's memory, which lives as long as the data does
        self.site_xpos, self.site_xmat, self.qpos, self.qvel = d.site_xpos, d.site_xmat, d.qpos, d.qvel
        self.qfrc_bias, self.ctrl, self.qM = d.qfrc_bias, d.ctrl, d.qM
        self.site = sim.model.site_name2id(c.eef_name)
        nv = self.model.nv
        self.qpos_index = np.asarray(c.qpos_index, dtype=np.intp)
        self.qvel_index = np.asarray(c.qvel_index, dtype=np.intp)
        self.arm_actuators = np.asarray(robot._ref_joint_actuator_indexes, dtype=np.intp)
        low, high = robot.torque_limits
        self.torque_low, self.torque_high = np.array(low), np.array(high)
        self.gripper_actuators = np.asarray([sim.model.actuator_name2id(a) for a in gripper.actuators], dtype=np.intp)
        # robosuite's grip_action: bias + weight * command, from the actuators' control ranges
        ctrl_range = sim.model.actuator_ctrlrange[self.gripper_actuators]
        self.gripper_bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
        self.gripper_weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
        self.gripper_speed = gripper.speed
        self.control_dim, self.action_dim = c.control_dim, robot.action_dim
        # MuJoCo's outputs
        self.jacp, self.jacr, self.full_mass = np.zeros((3, nv)), np.zeros((3, nv)), np.zeros((nv, nv))
        # The controller's kinematics, in the memory layouts robosuite's update leaves them in: its
        # column indexing makes the Jacobians and the mass matrix Fortran-ordered, and BLAS (numba's
        # and numpy's) rounds a product with a Fortran-ordered matrix differently from one with the
        # same values in C order.
        n = len(self.qvel_index)
        self.ee_pos, self.ee_ori_mat = np.zeros(3), np.zeros((3, 3))
        self.joint_pos, self.joint_vel = np.zeros(len(self.qpos_index)), np.zeros(n)
        self.J_pos, self.J_ori = np.zeros((3, n), order="F"), np.zeros((3, n), order="F")
        self.J_full, self.mass_matrix = np.zeros((6, n), order="F"), np.zeros((n, n), order="F")
        self.desired_force, self.desired_torque = np.zeros(3), np.zeros(3)
        # the controller's torques, the robot's clipped ones, the gripper's command
        self.torques, self.clipped_torques, self.gripper_command = np.zeros(n), np.zeros(n), np.zeros(2)

    def current(self, env) -> bool:
        robot = env.robots[0]
        return (env.sim.model._model is self.model and env.sim.data._data is self.data and robot is self.robot
                and robot.controller is self.controller and robot.gripper is self.gripper)

    def update_controller(self) -> None:
        """robosuite's ``Controller.update`` without its ``mj_forward`` (``mj_step1`` computed what it
        reads): the same values, written into this binding's arrays, which the controller then holds."""
        c, m, d = self.controller, self.model, self.data
        mujoco.mj_jacSite(m, d, self.jacp, self.jacr, self.site)  # both at once: the same values
        mujoco.mj_fullM(m, self.full_mass, self.qM)
        c.ee_pos_vel = np.dot(self.jacp, self.qvel)  # robosuite's get_site_xvelp, in numpy
        c.ee_ori_vel = np.dot(self.jacr, self.qvel)
        _kinematics(self.site_xpos, self.site_xmat, self.qpos, self.qvel, self.jacp, self.jacr, self.full_mass,
                    self.site, self.qpos_index, self.qvel_index, self.ee_pos, self.ee_ori_mat, self.joint_pos,
                    self.joint_vel, self.J_pos, self.J_ori, self.J_full, self.mass_matrix)
        c.ee_pos, c.ee_ori_mat, c.joint_pos, c.joint_vel = self.ee_pos, self.ee_ori_mat, self.joint_pos, self.joint_vel
        c.J_pos, c.J_ori, c.J_full, c.mass_matrix = self.J_pos, self.J_ori, self.J_full, self.mass_matrix
        c.new_update = False

    def run_controller(self, gripper_increment: np.ndarray) -> None:
        """robosuite's ``OperationalSpaceController.run_controller`` then ``SingleArm.control``'s
        clipping and gripper command, written to ``ctrl``."""
        c, robot, gripper = self.controller, self.robot, self.gripper
        _desired_wrench(c.goal_pos, c.goal_ori, c.ee_pos, c.ee_ori_mat, c.ee_pos_vel, c.ee_ori_vel, c.kp, c.kd,
                        self.desired_force, self.desired_torque)
        lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(c.mass_matrix, c.J_full, c.J_pos,
                                                                                 c.J_ori)
        # robosuite computes these products in numpy (numpy's BLAS, not numba's)
        decoupled_wrench = np.concatenate([np.dot(lambda_pos, self.desired_force),
                                           np.dot(lambda_ori, self.desired_torque)])
        _apply_torques(np.dot(c.J_full.T, decoupled_wrench), self.qfrc_bias, self.qvel_index,
                       nullspace_torques(c.mass_matrix, nullspace_matrix, c.initial_joint, c.joint_pos, c.joint_vel),
                       self.torque_low, self.torque_high, gripper.current_action, gripper_increment, self.gripper_bias,
                       self.gripper_weight, self.ctrl, self.arm_actuators, self.gripper_actuators, self.torques,
                       self.clipped_torques, self.gripper_command)
        c.torques, robot.torques, gripper.current_action = self.torques, self.clipped_torques, self.gripper_command
        c.new_update = True


# Arithmetic robosuite does in numpy, here in numba loops: elementwise operations and copies round
# alike in both (no fused multiply-add without fastmath); its numba functions are called as they are.

@numba.njit(cache=True)
def _clip(x, low, high):
    """numpy's clip of one float, in its order: a NaN stays NaN; the larger of x and low (x if
    ``x > low``), then the smaller of that and high."""
    if np.isnan(x):
        return x
    x = x if x > low else low
    return x if x < high else high


@numba.njit(cache=True)
def _kinematics(site_xpos, site_xmat, qpos, qvel, jacp, jacr, full_mass, site, qpos_index, qvel_index,
                ee_pos, ee_ori_mat, joint_pos, joint_vel, J_pos, J_ori, J_full, mass_matrix):
    """The copies robosuite's ``Controller.update`` makes from MuJoCo's data, into the given arrays."""
    for i in range(3):
        ee_pos[i] = site_xpos[site, i]
        for j in range(3):
            ee_ori_mat[i, j] = site_xmat[site, 3 * i + j]
    for k in range(len(qpos_index)):
        joint_pos[k] = qpos[qpos_index[k]]
    for k in range(len(qvel_index)):
        col = qvel_index[k]
        joint_vel[k] = qvel[col]
        for i in range(3):
            J_pos[i, k] = J_full[i, k] = jacp[i, col]
            J_ori[i, k] = J_full[3 + i, k] = jacr[i, col]
        for row in range(len(qvel_index)):
            mass_matrix[row, k] = full_mass[qvel_index[row], col]


@numba.njit(cache=True)
def _desired_wrench(goal_pos, goal_ori, ee_pos, ee_ori_mat, ee_pos_vel, ee_ori_vel, kp, kd, desired_force,
                    desired_torque):
    """``run_controller``'s desired force and torque (fixed impedance, no interpolators): position
    error times kp plus negated velocity times kd, each product rounded, then their sum."""
    ori_error = orientation_error(goal_ori, ee_ori_mat)
    for i in range(3):
        desired_force[i] = (goal_pos[i] - ee_pos[i]) * kp[i] + (-ee_pos_vel[i]) * kd[i]
        desired_torque[i] = ori_error[i] * kp[3 + i] + (-ee_ori_vel[i]) * kd[3 + i]


@numba.njit(cache=True)
def _apply_torques(joint_torques, qfrc_bias, qvel_index, nullspace, torque_low, torque_high, gripper_action,
                   gripper_increment, gripper_bias, gripper_weight, ctrl, arm_actuators, gripper_actuators,
                   torques, clipped, command):
    """The end of ``run_controller`` (plus gravity compensation, plus nullspace torques), then
    ``SingleArm.control``: the torques clipped to the actuators' range, ``PandaGripper.format_action``'s
    incremental command (``current + increment`` clipped to [-1, 1]; a fresh command has one value,
    broadcast) and ``grip_action``'s scaling, both written to ``ctrl``; the torques, clipped torques
    and command into the last three arrays."""
    for k in range(len(qvel_index)):
        t = joint_torques[k] + qfrc_bias[qvel_index[k]]
        t += nullspace[k]
        torques[k] = t
        clipped[k] = _clip(t, torque_low[k], torque_high[k])
        ctrl[arm_actuators[k]] = clipped[k]
    for i in range(len(gripper_increment)):
        g = gripper_action[i if len(gripper_action) > 1 else 0] + gripper_increment[i]
        command[i] = _clip(g, -1.0, 1.0)
        ctrl[gripper_actuators[i]] = gripper_bias[i] + gripper_weight[i] * command[i]


class SplitStep:
    """The split control step for one robosuite environment (see the module docstring)."""

    def __init__(self, env):
        self.env = env
        self._b: _Binding | None = None

    def __call__(self, action: np.ndarray, applied_controls: list | None = None) -> None:
        """One control step of ``action`` (the robot's action, as ``env.step`` takes it);
        ``applied_controls``, if given, gets a copy of ``ctrl`` as each substep applied it."""
        env = self.env
        if env.done:
            raise ValueError("executing action in terminated episode")
        b = self._b
        if b is None or not b.current(env):
            b = self._b = _Binding(env)
        if len(action) != b.action_dim:
            raise GeocondError(f"action: expected {b.action_dim} values, got {len(action)}")
        m, d, c = b.model, b.data, b.controller
        arm_action, gripper_action = action[: b.control_dim], action[b.control_dim:]
        # PandaGripper.format_action's increment, the same in each substep of this action
        gripper_increment = np.array([-1.0, 1.0]) * b.gripper_speed * np.sign(gripper_action)
        env.timestep += 1
        for substep in range(int(env.control_timestep / env.model_timestep)):
            mujoco.mj_step1(m, d)
            # after a reset robosuite's first substep runs on the kinematics cached when the
            # controller was built (new_update is False then), and so does this one
            if c.new_update:
                b.update_controller()
            if substep == 0:
                c.set_goal(arm_action)
            b.run_controller(gripper_increment)
            if applied_controls is not None:
                applied_controls.append(b.ctrl.copy())
            mujoco.mj_step2(m, d)
        env.cur_time += env.control_timestep
        env.done = (env.timestep >= env.horizon) and not env.ignore_done
        env._post_process()


class RobosuiteStep:
    """robosuite's own ``env.step`` (LIBERO's ``ControlEnv.step``), its result dropped."""

    def __init__(self, env):
        self.env = env

    def __call__(self, action: np.ndarray) -> None:
        self.env.step(action)


# name -> the control step's class, built on a robosuite environment
CONTROL_STEPS = {"split": SplitStep, "robosuite": RobosuiteStep}


def make_control_step(name: str, env):
    """The control step ``name`` (:data:`CONTROL_STEPS`) of robosuite environment ``env``."""
    if name not in CONTROL_STEPS:
        raise InputError(f"control_step: {name!r}; expected one of {', '.join(CONTROL_STEPS)}")
    return CONTROL_STEPS[name](env)
