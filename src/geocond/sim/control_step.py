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
  takes in numpy (the end-effector velocities, the decoupled wrench, the joint torques) as numba's
  ``np.dot``, which calls OpenBLAS' ``gemv`` on the same memory layouts as numpy's (BLAS rounds a
  product with a Fortran-ordered matrix differently from one with the same values in C order, so
  the layouts are robosuite's); the elementwise steps and copies as loops (they round alike: no
  fused multiply-add without fastmath); the goal from the controller's own ``set_goal``;
* ``mj_step2`` finishes the step (actuation, acceleration, constraints, Euler integration).

The first substep runs from Python up to the goal (``set_goal`` is robosuite's Python); the rest of
the control step is one compiled loop (:func:`_substeps`) that calls MuJoCo's C functions by name,
so a substep costs no Python (compiled on first use, ~9 s, and cached beside this module). MuJoCo
warnings go to Python's logging (:func:`geocond.sim.libero_setup.ensure_libero`); a MuJoCo error
inside the loop (its stack or arena exhausted, never seen in LIBERO-Spatial) ends the process with
MuJoCo's message, where the ``mujoco`` package would raise ``FatalError``.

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
variable impedance, several robots, robosuite's numba turned off) with the reason, rather than
stepping it differently.
"""

from __future__ import annotations

from pathlib import Path

import llvmlite.binding
import numba
import numpy as np

from geocond.errors import GeocondError, InputError
from geocond.sim.libero_setup import ensure_libero

ensure_libero()  # MUJOCO_GL (read when MuJoCo is imported) and LIBERO's config first
import mujoco  # noqa: E402
from robosuite.controllers.osc import OperationalSpaceController  # noqa: E402
from robosuite.models.grippers.panda_gripper import PandaGripper  # noqa: E402
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error  # noqa: E402


def _mujoco_library() -> Path:
    """The MuJoCo library the ``mujoco`` package ships and has loaded."""
    folder = Path(mujoco.__file__).parent
    found = sorted(folder.glob("libmujoco.so*")) + sorted(folder.glob("libmujoco*.dylib")) + sorted(
        folder.glob("mujoco.dll"))
    if not found:
        raise GeocondError(f"{folder}: no MuJoCo library (libmujoco.so*, libmujoco*.dylib or mujoco.dll) in the "
                           "mujoco package; geocond.sim.control_step calls its C functions")
    return found[0]


def _mujoco_function(name: str, *argument_types):
    """MuJoCo's C function ``name`` for numba code, resolved by name when the code is linked
    (pointers passed as integers: ``MjModel._address``, ``array.ctypes.data``)."""
    return numba.types.ExternalFunction(name, numba.types.void(*argument_types))


# where numba's linker finds MuJoCo's symbols (a dlopen of the library the package already loaded)
llvmlite.binding.load_library_permanently(str(_mujoco_library()))
_ptr = numba.types.uintp
_mj_step1 = _mujoco_function("mj_step1", _ptr, _ptr)
_mj_step2 = _mujoco_function("mj_step2", _ptr, _ptr)
_mj_jacSite = _mujoco_function("mj_jacSite", _ptr, _ptr, _ptr, _ptr, numba.types.intc)
_mj_fullM = _mujoco_function("mj_fullM", _ptr, _ptr, _ptr)


def check_supported(env) -> None:
    """Raise :class:`GeocondError` naming what differs from the set-up :class:`SplitStep`
    reproduces: one robot, OSC_POSE (fixed impedance, delta control, uncoupled, no
    interpolators), a :class:`PandaGripper`, the Euler integrator, robosuite's numba functions."""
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
    compiled = (opspace_matrices, nullspace_torques, orientation_error)
    if not all(isinstance(f, numba.core.registry.CPUDispatcher) for f in compiled):
        problems.append("robosuite's numba functions not compiled (robosuite.macros.ENABLE_NUMBA is False: its "
                        "numpy code rounds differently)")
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
        self.model_address, self.data_address = self.model._address, self.data._address  # for MuJoCo's C functions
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
        self.ee_pos_vel, self.ee_ori_vel = np.zeros(3), np.zeros(3)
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

    def adopt_controller_kinematics(self) -> None:
        """Copy the kinematics the controller holds (those cached when it was built, after a reset)
        into this binding's arrays, in their layouts, and hand the controller these arrays: from
        then on the substeps update them in place."""
        c = self.controller
        for name in ("ee_pos", "ee_ori_mat", "ee_pos_vel", "ee_ori_vel", "joint_pos", "joint_vel", "J_pos", "J_ori",
                     "J_full", "mass_matrix"):
            mine = getattr(self, name)
            if getattr(c, name) is not mine:
                np.copyto(mine, getattr(c, name))
                setattr(c, name, mine)

    def update_kinematics(self) -> None:
        """The controller's update after ``mj_step1`` (:func:`_update_kinematics`)."""
        _update_kinematics(self.model_address, self.data_address, self.site_xpos, self.site_xmat, self.qpos,
                           self.qvel, self.qM, self.site, self.qpos_index, self.qvel_index, self.jacp, self.jacr,
                           self.full_mass, self.ee_pos, self.ee_ori_mat, self.ee_pos_vel, self.ee_ori_vel,
                           self.joint_pos, self.joint_vel, self.J_pos, self.J_ori, self.J_full, self.mass_matrix)
        self.controller.new_update = False

    def substeps(self, count: int, gripper_increment: np.ndarray, applied: np.ndarray) -> None:
        """``count`` substeps (:func:`_substeps`), the first one's ``mj_step1``, update and goal
        done; ``applied`` gets ``ctrl`` per substep (no rows: not recorded)."""
        c, gripper = self.controller, self.gripper
        _substeps(self.model_address, self.data_address, count, self.site_xpos, self.site_xmat, self.qpos,
                  self.qvel, self.qM, self.qfrc_bias, self.ctrl, self.site, self.qpos_index, self.qvel_index,
                  self.jacp, self.jacr, self.full_mass, self.ee_pos, self.ee_ori_mat, self.ee_pos_vel,
                  self.ee_ori_vel, self.joint_pos, self.joint_vel, self.J_pos, self.J_ori, self.J_full,
                  self.mass_matrix, c.goal_pos, c.goal_ori, c.kp, c.kd, c.initial_joint, self.torque_low,
                  self.torque_high, gripper.current_action, gripper_increment, self.gripper_bias,
                  self.gripper_weight, self.arm_actuators, self.gripper_actuators, self.desired_force,
                  self.desired_torque, self.torques, self.clipped_torques, self.gripper_command, applied)
        c.torques, self.robot.torques, gripper.current_action = self.torques, self.clipped_torques, self.gripper_command
        c.new_update = True


# The substeps' arithmetic, in robosuite's order: its numba functions (``opspace_matrices``,
# ``nullspace_torques``, ``orientation_error``) as they are; its numpy products as numba's ``np.dot``
# (both call OpenBLAS' gemv on the same layouts: tests/sim/test_sim_control_step.py checks the states
# to the bit against robosuite's step); elementwise steps and copies as loops (they round alike: no
# fused multiply-add without fastmath). MuJoCo's functions are called by name from its library.

@numba.njit(cache=True)
def _clip(x, low, high):
    """numpy's clip of one float, in its order: a NaN stays NaN; the larger of x and low (x if
    ``x > low``), then the smaller of that and high."""
    if np.isnan(x):
        return x
    x = x if x > low else low
    return x if x < high else high


@numba.njit(cache=True)
def _update_kinematics(m, d, site_xpos, site_xmat, qpos, qvel, qM, site, qpos_index, qvel_index, jacp, jacr,
                       full_mass, ee_pos, ee_ori_mat, ee_pos_vel, ee_ori_vel, joint_pos, joint_vel, J_pos, J_ori,
                       J_full, mass_matrix):
    """robosuite's ``Controller.update`` without its ``mj_forward`` (``mj_step1`` computed what it
    reads), into the given arrays: the site Jacobians (both at once: the same values), the end
    effector's velocities (robosuite's ``get_site_xvelp``/``xvelr``: a product with ``qvel``), the
    copies, the mass matrix's arm block."""
    _mj_jacSite(m, d, jacp.ctypes.data, jacr.ctypes.data, np.intc(site))
    _mj_fullM(m, full_mass.ctypes.data, qM.ctypes.data)
    ee_pos_vel[:] = np.dot(jacp, qvel)
    ee_ori_vel[:] = np.dot(jacr, qvel)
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
def _run_controller(goal_pos, goal_ori, ee_pos, ee_ori_mat, ee_pos_vel, ee_ori_vel, kp, kd, initial_joint,
                    joint_pos, joint_vel, J_pos, J_ori, J_full, mass_matrix, qfrc_bias, qvel_index, torque_low,
                    torque_high, gripper_action, gripper_increment, gripper_bias, gripper_weight, ctrl,
                    arm_actuators, gripper_actuators, desired_force, desired_torque, torques, clipped, command):
    """``OperationalSpaceController.run_controller`` (fixed impedance, uncoupled, no interpolators),
    then ``SingleArm.control``: the torques clipped to the actuators' range, ``PandaGripper``'s
    incremental command (``current + increment`` clipped to [-1, 1]; a fresh command has one value,
    broadcast) and ``grip_action``'s scaling, written to ``ctrl``; the torques, clipped torques and
    command into the last three arrays."""
    # the desired force and torque: position error times kp plus negated velocity times kd
    ori_error = orientation_error(goal_ori, ee_ori_mat)
    for i in range(3):
        desired_force[i] = (goal_pos[i] - ee_pos[i]) * kp[i] + (-ee_pos_vel[i]) * kd[i]
        desired_torque[i] = ori_error[i] * kp[3 + i] + (-ee_ori_vel[i]) * kd[3 + i]
    lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(mass_matrix, J_full, J_pos, J_ori)
    decoupled_wrench = np.concatenate((np.dot(lambda_pos, desired_force), np.dot(lambda_ori, desired_torque)))
    joint_torques = np.dot(J_full.T, decoupled_wrench)
    nullspace = nullspace_torques(mass_matrix, nullspace_matrix, initial_joint, joint_pos, joint_vel)
    for k in range(len(qvel_index)):  # plus gravity compensation, plus the nullspace torques
        t = joint_torques[k] + qfrc_bias[qvel_index[k]]
        t += nullspace[k]
        torques[k] = t
        clipped[k] = _clip(t, torque_low[k], torque_high[k])
        ctrl[arm_actuators[k]] = clipped[k]
    for i in range(len(gripper_increment)):
        g = gripper_action[i if len(gripper_action) > 1 else 0] + gripper_increment[i]
        command[i] = _clip(g, -1.0, 1.0)
        ctrl[gripper_actuators[i]] = gripper_bias[i] + gripper_weight[i] * command[i]


@numba.njit(cache=True)
def _substeps(m, d, count, site_xpos, site_xmat, qpos, qvel, qM, qfrc_bias, ctrl, site, qpos_index,
              qvel_index, jacp, jacr, full_mass, ee_pos, ee_ori_mat, ee_pos_vel, ee_ori_vel, joint_pos, joint_vel,
              J_pos, J_ori, J_full, mass_matrix, goal_pos, goal_ori, kp, kd, initial_joint, torque_low, torque_high,
              gripper_action, gripper_increment, gripper_bias, gripper_weight, arm_actuators, gripper_actuators,
              desired_force, desired_torque, torques, clipped, command, applied):
    """``count`` substeps of one control step, the first one's ``mj_step1``, update and goal already
    done: each ``mj_step1``, the controller's update, its torques and the gripper's command into
    ``ctrl``, ``mj_step2``. The gripper's command carries from one substep to the next (robosuite's
    ``format_action`` runs every substep); ``applied`` gets ``ctrl`` per substep unless it has no rows."""
    for k in range(count):
        if k > 0:
            _mj_step1(m, d)
            _update_kinematics(m, d, site_xpos, site_xmat, qpos, qvel, qM, site, qpos_index, qvel_index, jacp, jacr,
                               full_mass, ee_pos, ee_ori_mat, ee_pos_vel, ee_ori_vel, joint_pos, joint_vel, J_pos,
                               J_ori, J_full, mass_matrix)
        current_command = gripper_action if k == 0 else command
        _run_controller(goal_pos, goal_ori, ee_pos, ee_ori_mat, ee_pos_vel, ee_ori_vel, kp, kd, initial_joint,
                        joint_pos, joint_vel, J_pos, J_ori, J_full, mass_matrix, qfrc_bias, qvel_index, torque_low,
                        torque_high, current_command, gripper_increment, gripper_bias,
                        gripper_weight, ctrl, arm_actuators, gripper_actuators, desired_force, desired_torque, torques,
                        clipped, command)
        if applied.shape[0] > 0:
            applied[k, :] = ctrl
        _mj_step2(m, d)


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
        c = b.controller
        arm_action, gripper_action = action[: b.control_dim], action[b.control_dim:]
        # PandaGripper.format_action's increment, the same in each substep of this action
        gripper_increment = np.array([-1.0, 1.0]) * b.gripper_speed * np.sign(gripper_action)
        count = int(env.control_timestep / env.model_timestep)
        applied = np.empty((count if applied_controls is not None else 0, b.model.nu))
        env.timestep += 1
        # the first substep's mj_step1 and the controller's goal here, the rest in _substeps
        mujoco.mj_step1(b.model, b.data)
        b.adopt_controller_kinematics()
        # after a reset robosuite's first substep runs on the kinematics cached when the controller
        # was built (new_update is False then), and so does this one
        if c.new_update:
            b.update_kinematics()
        c.set_goal(arm_action)
        b.substeps(count, gripper_increment, applied)
        if applied_controls is not None:
            applied_controls.extend(applied)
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
