"""LIBERO-Spatial task environment with a small, typed interface.

``LiberoTaskEnv(task_id, cfg)`` wraps LIBERO's ``ControlEnv`` (robosuite 1.4, OSC_POSE, 20 Hz)
for one task of the ``libero_spatial`` suite (task order 0, so ``task_id`` is LIBERO's index).

Choices (documented, tested):

* **Soft reset** by default (``SimConfig.hard_reset=False``): the MuJoCo model is built once
  and reused; ``reset`` seeds NumPy's global RNG with ``seed`` (LIBERO's placement samplers
  draw from it; they also place *fixtures*, e.g. the wooden cabinet of task 4 within +-1 cm,
  which are not part of the stored init state), resets the sim data (``mj_resetData`` zeroes
  the solver warm start), the gripper's incremental command and the controller, loads the
  LIBERO init state, then settles with ``settle_steps`` no-op steps (gripper open).
  Rollouts are therefore a deterministic function of (task, init_state_id, seed, actions).
  ``start_from_state`` instead starts an episode at a stored state (a training demonstration's
  ``states[0]``: the fit check and the frame diagnostic), in the demo's scene and without settling.
  A hard reset reloads the XML each episode (1.9-5 s vs 0.35-0.65 s measured on this
  machine kind with rendering) and gives the same determinism guarantee.
* **Rendering** is done by geocond with ``mujoco.Renderer`` for exactly the cameras listed
  in ``SimConfig.cameras`` (empty: nothing is rendered and no GL context is created);
  robosuite's own camera observables are disabled. Like robosuite's cameras it draws the visual
  geoms only (not the collision geoms), and it draws them from a render-only copy of the model
  whose large visual meshes are decimated to ``render_max_faces`` faces (default 2,000), leaving
  out, per camera, the geoms wholly outside its view (``view_cull``; identical images)
  (:mod:`geocond.sim.render_meshes`; physics never sees the copy). ``multisample`` (MSAA, the
  MuJoCo default of 4 samples) and ``reflections`` are off by default. When no light casts a
  shadow (none in LIBERO-Spatial) the copy has no shadow map (``shadowsize`` 0: identical images;
  the renderer's context builds ~0.7 s faster without the 4096 x 4096 depth buffer). On a CPU (llvmpipe) a
  frame costs what its vertices cost, not its pixels: two 32-px cameras with full meshes take ~4x
  the defaults' rendering time (``bench/bench_env.py``); with the defaults a rendered step costs
  3.3x (32 px) the physics-only step (``bench/bench_sim_floor.py``, docs/benchmarks.md).
  Images are returned upright (uint8, HxWx3), keys ``"agentview"`` and ``"wrist"``.
* **Control step**: :mod:`geocond.sim.control_step` runs robosuite's 25 substeps per action with
  MuJoCo's split step and without robosuite's redundant forward dynamics and observables, to the
  bit the same states as robosuite's ``env.step`` (``control_step="robosuite"`` runs that instead).
  LIBERO's success test asks :mod:`geocond.sim.contacts` (robosuite's contact test on geom ids, the
  same answers).
* Poses are read from the simulator directly, with robosuite's definitions: EE position =
  ``gripper0_grip_site`` position, EE quaternion = body ``robot0_right_hand`` (xyzw);
  object/goal = bodies of ``obj_of_interest[0]`` / ``[1]`` (akita_black_bowl_1 / plate_1 for
  LIBERO-Spatial).
* ``proprio`` (8, float32): :data:`geocond.geometry.PROPRIO` (EE position, EE axis-angle as
  robosuite's quat2axisangle, gripper finger qpos).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from geocond.actions import NOOP_ACTION
from geocond.errors import GeocondError, InputError
from geocond.geometry import POSE, PROPRIO
from geocond.sim import contacts
from geocond.sim.configuration import CAMERA_KEYS, SimConfig
from geocond.sim.libero_setup import assets_dir, ensure_libero
from geocond.sim.render_meshes import HIDDEN_GROUP, ViewCull, render_model
from geocond.sim.scene_cache import compiling_through


@dataclass
class Observation:
    """One observation. Quaternions are xyzw; positions in metres, world frame."""

    images: dict[str, np.ndarray]
    proprio: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    obj_pos: np.ndarray
    obj_quat: np.ndarray
    goal_pos: np.ndarray
    goal_quat: np.ndarray
    gripper_qpos: np.ndarray
    success: bool
    t: int
    joint_qpos: np.ndarray | None = None  # arm joint positions (7), for LIBERO's joint_states

    def poses(self) -> np.ndarray:
        """The (21,) pose row of :data:`geocond.geometry.POSE`."""
        return POSE.pack(ee_pos=self.ee_pos, ee_quat=self.ee_quat, obj_pos=self.obj_pos,
                         obj_quat=self.obj_quat, goal_pos=self.goal_pos, goal_quat=self.goal_quat)


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.array([q[1], q[2], q[3], q[0]], dtype=np.float64)


def task_info(task_id: int, suite: str = "libero_spatial") -> dict[str, Any]:
    """Name, BDDL path, instruction and init states of one task (no simulator built)."""
    ensure_libero()
    from libero.libero import benchmark
    from libero.libero.envs import bddl_utils

    bench = benchmark.get_benchmark_dict()[suite]()
    if not 0 <= task_id < bench.n_tasks:
        raise InputError(f"task {task_id}: expected 0..{bench.n_tasks - 1} for suite {suite}")
    task = bench.get_task(task_id)
    bddl = bench.get_task_bddl_file_path(task_id)
    return {
        "name": task.name,
        "bddl_file": bddl,
        "problem_folder": task.problem_folder,
        "instruction": bddl_utils.get_problem_info(bddl)["language_instruction"],
        "init_states": np.asarray(bench.get_task_init_states(task_id)),
    }


def _rewrite_libero_assets(xml: str) -> str:
    """Point mesh/texture files under a foreign ``.../assets/...`` LIBERO folder at ours."""
    import xml.etree.ElementTree as ET


    root = ET.fromstring(xml)
    ours = str(assets_dir())
    for elem in root.iter():
        if elem.tag not in ("mesh", "texture", "hfield", "skin") or not elem.get("file"):
            continue
        parts = elem.get("file").split("/")
        if "robosuite" in parts or "assets" not in parts or elem.get("file").startswith(ours):
            continue
        i = max(k for k, v in enumerate(parts) if v == "assets")
        elem.set("file", "/".join([ours] + parts[i + 1 :]))
    return ET.tostring(root, encoding="unicode")


class LiberoTaskEnv:
    """One LIBERO task. See the module docstring for reset/rendering semantics."""

    def __init__(self, task_id: int, cfg: SimConfig | None = None, control_step: str = "split"):
        self.cfg = cfg or SimConfig()
        self.task_id = int(task_id)
        info = task_info(self.task_id, self.cfg.suite)
        self.task_name: str = info["name"]
        self.bddl_file: str = info["bddl_file"]
        self.problem_folder: str = info["problem_folder"]
        self.instruction: str = info["instruction"]
        self.init_states: np.ndarray = info["init_states"]
        self.n_init_states: int = int(len(self.init_states))
        from libero.libero.envs.env_wrapper import ControlEnv

        self.env_kwargs = dict(
            bddl_file_name=self.bddl_file,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            hard_reset=self.cfg.hard_reset,
            ignore_done=True,
            horizon=self.cfg.max_steps + self.cfg.settle_steps + 1000,
            control_freq=20,
            camera_heights=self.cfg.camera_size,
            camera_widths=self.cfg.camera_size,
        )
        with compiling_through():  # the task's compiled scene from the scene cache (geocond.sim.scene_cache)
            self._ctl = ControlEnv(**self.env_kwargs)
        from geocond.sim.control_step import make_control_step

        # "split": robosuite's control step without its redundant forward dynamics, bit-identical
        # (geocond.sim.control_step); "robosuite": its own env.step
        self._control_step = make_control_step(control_step, self._ctl.env)
        # LIBERO's success test through robosuite's contact test on geom ids, the same answers
        # (geocond.sim.contacts)
        contacts.install(self._ctl.env)
        self.problem_name: str = self._ctl.problem_name
        self._renderer = None
        self._renderer_model = None
        self._loaded_xml: str | None = None  # the XML of the model load_model_xml built last
        self.t = 0
        self.init_state_id: int | None = None
        self.seed: int | None = None
        self._bind()

    # ---- simulator handles -------------------------------------------------------------
    @property
    def raw(self):
        """The robosuite/LIBERO environment (``BDDLBaseDomain``)."""
        return self._ctl.env

    @property
    def sim(self):
        return self._ctl.env.sim

    def _bind(self) -> None:
        env = self.raw
        robot = env.robots[0]
        self._eef_site = robot.eef_site_id
        self._eef_body = env.sim.model.body_name2id(robot.robot_model.eef_name)
        self._grip_qpos_idx = list(robot._ref_gripper_joint_pos_indexes)
        self._joint_qpos_idx = list(robot._ref_joint_pos_indexes)
        self.obj_name, self.goal_name = env.obj_of_interest[0], env.obj_of_interest[1]
        self._obj_body = env.obj_body_id[self.obj_name]
        self._goal_body = env.obj_body_id[self.goal_name]

    def object_joint(self, name: str | None = None) -> str:
        """Name of the free joint of a movable object (default: the manipulated object)."""
        obj = self.raw.objects_dict[name or self.obj_name]
        return obj.joints[-1]

    # ---- rendering ---------------------------------------------------------------------
    def _get_renderer(self):
        import copy

        import mujoco


        model = self.sim.model._model
        if self._renderer is not None and self._renderer_model is model:
            return self._renderer
        if self._renderer is not None:
            self._renderer.close()
        size = self.cfg.camera_size
        drawn = render_model(model, self.cfg.render_max_faces)
        if drawn is model:  # the renderer changes its model (view culling, buffer size): never the physics one
            drawn = copy.copy(model)
        drawn.vis.global_.offwidth = max(drawn.vis.global_.offwidth, size)
        drawn.vis.global_.offheight = max(drawn.vis.global_.offheight, size)
        if not self.cfg.multisample:
            drawn.vis.quality.offsamples = 0
        casts_shadows = self.cfg.shadows and bool(np.any(drawn.light_castshadow))
        if not casts_shadows:  # no shadow map is ever drawn (LIBERO's lights cast none): skip its buffer
            drawn.vis.quality.shadowsize = 0
        r = mujoco.Renderer(drawn, height=size, width=size, max_geom=2000)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(self.cfg.reflections)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(self.cfg.shadows)
        # robosuite's cameras show the visual geoms only (group 1); its collision geoms (group 0)
        # are drawn in colour by MuJoCo's default options, on top of the visual meshes.
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[0] = 0
        self._scene_option.geomgroup[HIDDEN_GROUP] = 0
        # a geom outside the view can still show up in a reflection or a shadow
        self._view_cull = ViewCull(drawn, enabled=self.cfg.view_cull and not self.cfg.reflections and not casts_shadows)
        self._camera_ids = {cam: drawn.camera(cam).id for cam in self.cfg.cameras}
        self._drawn = drawn
        self._renderer, self._renderer_model = r, model
        return r

    def render(self) -> dict[str, np.ndarray]:
        """Render the configured cameras (upright uint8 HxWx3)."""
        if not self.cfg.cameras:
            return {}
        r = self._get_renderer()
        data = self.sim.data._data
        out = {}
        for cam in self.cfg.cameras:
            self._view_cull.hide_outside(self._drawn, data, self._camera_ids[cam])
            r.update_scene(data, camera=cam, scene_option=self._scene_option)
            # mujoco.Renderer flips rows already; LIBERO's cameras also need a left-right flip
            # (robosuite's raw frames are rotated 180 degrees).
            out[CAMERA_KEYS[cam]] = np.ascontiguousarray(r.render()[:, ::-1])
        return out

    # ---- observations ------------------------------------------------------------------
    def observe(self, render: bool = True) -> Observation:
        """Observe the current state. ``mj_forward`` first: after ``mj_step`` MuJoCo's positions
        (xpos, site_xpos, contacts) still describe the previous substep, so robosuite's own
        observables lag the state by 2 ms; forwarding makes every observation a pure function
        of ``get_state()`` (what the cache replays) and does not alter the dynamics."""
        self.sim.forward()
        d = self.sim.data
        ee_pos = np.array(d.site_xpos[self._eef_site], dtype=np.float64)
        ee_quat = _wxyz_to_xyzw(d.body_xquat[self._eef_body])
        grip = np.array(d.qpos[self._grip_qpos_idx], dtype=np.float64)
        return Observation(
            images=self.render() if render else {},
            proprio=PROPRIO.make(ee_pos, ee_quat, grip),
            ee_pos=ee_pos,
            ee_quat=ee_quat,
            obj_pos=np.array(d.body_xpos[self._obj_body], dtype=np.float64),
            obj_quat=_wxyz_to_xyzw(d.body_xquat[self._obj_body]),
            goal_pos=np.array(d.body_xpos[self._goal_body], dtype=np.float64),
            goal_quat=_wxyz_to_xyzw(d.body_xquat[self._goal_body]),
            gripper_qpos=grip,
            success=bool(self._ctl.check_success()),
            t=self.t,
            joint_qpos=np.array(d.qpos[self._joint_qpos_idx], dtype=np.float64),
        )

    # ---- episode API -------------------------------------------------------------------
    def reset(self, init_state_id: int, seed: int = 0, settle: bool = True) -> Observation:
        """Load LIBERO init state ``init_state_id`` and settle with no-ops; ``t`` restarts at 0."""
        if not 0 <= init_state_id < self.n_init_states:
            raise InputError(
                f"task {self.task_id}: init_state_id {init_state_id} out of range 0..{self.n_init_states - 1}"
            )
        np.random.seed(int(seed) % (2**32))
        self._loaded_xml = None  # placement sampling may move fixtures of the loaded model
        self._ctl.reset()
        if self.cfg.hard_reset:
            self._bind()
        self._zero_gripper_commands()
        self._ctl.set_init_state(self.init_states[init_state_id])
        if settle:
            for _ in range(self.cfg.settle_steps):
                self._control_step(NOOP_ACTION)
        self.t = 0
        self.init_state_id, self.seed = int(init_state_id), int(seed)
        return self.observe()

    def _zero_gripper_commands(self) -> None:
        """robosuite keeps each gripper's incremental command across resets: start it at zero."""
        for robot in self.raw.robots:
            if robot.gripper is not None:
                robot.gripper.current_action = np.zeros(robot.gripper.dof)

    def start_from_state(self, state: np.ndarray, *, init_state_id: int | None = None, seed: int = 0,
                         model_file: str | None = None) -> Observation:
        """Start an episode at a stored simulator state (a demonstration's ``states[0]``), in the
        demonstration's scene, rebuilt as :func:`geocond.data.cache.replay_demo` rebuilds it: with
        ``init_state_id`` (our demos) by ``reset(init_state_id, seed, settle=False)`` (``seed``: the
        demo's, which placed its fixtures), else from ``model_file`` (official demos; NumPy's global
        RNG seeded with ``seed`` first). Then the state is loaded as LIBERO loads an init state
        (``set_init_state``), with no settling steps: a demo's first frame is already where its
        recording started, so ``t`` = 0 is that frame, and step ``t`` of the episode lines up with
        frame ``t`` of the demo (and of its cache). A function of its arguments alone, whatever the
        environment ran before, so a replay in a fresh environment starts from the same state."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if init_state_id is not None:
            self.reset(int(init_state_id), seed=seed, settle=False)
        elif model_file is not None:
            np.random.seed(int(seed) % (2**32))
            self.load_model_xml(model_file)
            self._zero_gripper_commands()
        else:
            raise InputError(f"task {self.task_id}: a start state needs an init_state_id (and its seed) or a "
                             "model_file to rebuild its scene from")
        expected = 1 + self.sim.model.nq + self.sim.model.nv
        if state.shape != (expected,):
            raise InputError(f"task {self.task_id}: a start state of {state.size} values; this scene's "
                             f"[time, qpos, qvel] has {expected}")
        self._ctl.set_init_state(state)
        self.t = 0
        self.init_state_id = None if init_state_id is None else int(init_state_id)
        self.seed = int(seed)
        return self.observe()

    def step(self, action: np.ndarray, render: bool = True) -> Observation:
        """Execute one action; ``render=False`` skips the cameras of this observation (a replay's
        video renders every n-th step; rendering does not touch the physics)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (7,) or not np.all(np.isfinite(a)):
            raise GeocondError(f"action: expected 7 finite values, got shape {a.shape}")
        self._control_step(np.clip(a, -1.0, 1.0))
        self.t += 1
        return self.observe(render=render)

    @property
    def done(self) -> bool:
        return self.t >= self.cfg.max_steps

    def get_state(self) -> np.ndarray:
        """Flattened MuJoCo state as LIBERO stores it: [time, qpos (nq), qvel (nv)]."""
        return np.asarray(self.sim.get_state().flatten(), dtype=np.float64)

    def set_state(self, state: np.ndarray, render: bool = True) -> Observation:
        """Set a flattened state (e.g. a stored demo frame), forward, observe."""
        self._ctl.set_state(np.asarray(state, dtype=np.float64))
        return self.observe(render=render)

    def refresh(self) -> None:
        """Recompute derived quantities and robosuite observables after editing qpos/qvel."""
        self.sim.forward()
        self._ctl._post_process()
        self._ctl._update_observables(force=True)

    def model_xml(self) -> str:
        return self.sim.model.get_xml()

    def load_model_xml(self, xml: str) -> None:
        """Rebuild the simulator from a stored MuJoCo XML (LIBERO's per-demo ``model_file``;
        asset paths are rewritten to this machine's LIBERO assets), as LIBERO's own replay does.
        Consecutive demos of one scene (the same XML) compile it once."""
        from libero.libero.utils.utils import postprocess_model_xml

        xml = _rewrite_libero_assets(postprocess_model_xml(xml, {}))
        if xml == self._loaded_xml:
            # The same scene as the model loaded last, untouched since (``reset`` forgets it, as
            # LIBERO's placement sampling may move fixtures): do what robosuite's
            # reset_from_xml_string does after compiling, and keep the model (and the renderer's).
            self.raw.deterministic_reset = True
            try:
                self.raw.reset()
            finally:
                self.raw.deterministic_reset = False
        else:
            self._ctl.reset_from_xml_string(xml)
        self._ctl.env.sim.reset()
        self._loaded_xml = xml
        self._bind()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        if self._ctl is not None:
            self._ctl.close()
            self._ctl = None

    def __enter__(self) -> "LiberoTaskEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def build_in_background(task_id: int, cfg: SimConfig | None = None):
    """A ``concurrent.futures.Future`` of ``LiberoTaskEnv(task_id, cfg)``, built in a thread of its own so
    that a job's other start-up (loading the host) runs meanwhile: MuJoCo compiles or loads the scene
    without holding the GIL. Pass the future to :func:`close_when_built` when done with it."""
    from concurrent.futures import ThreadPoolExecutor

    ensure_libero()  # in this thread: it writes LIBERO's config once
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"simulator-task{task_id}")
    try:
        future = pool.submit(LiberoTaskEnv, task_id, cfg)
    finally:
        pool.shutdown(wait=False)  # the build goes on; the thread ends with it
    return future


def close_when_built(future) -> None:
    """Close a :func:`build_in_background` future's environment once it is built (again: closing is
    idempotent), so that one nobody took (its caller failed first) does not outlive the job."""
    future.add_done_callback(lambda f: None if f.cancelled() or f.exception() else f.result().close())
