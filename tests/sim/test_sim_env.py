"""Real-simulator tests (LIBERO-Spatial through hf-libero, MuJoCo, EGL). Small cameras, few steps.

A task's simulator built in a thread of its own (geocond.sim.env.build_in_background: how an evaluation
job builds its first task's while the host loads) steps bit-identically to one built in the caller's
thread, and one nobody takes is closed once it is built."""

import time

import numpy as np
import pytest

pytestmark = pytest.mark.sim

from geocond.features import compute_features  # noqa: E402


@pytest.fixture(scope="module")
def env0():
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    env = LiberoTaskEnv(0, SimConfig(camera_size=32))
    yield env
    env.close()


@pytest.fixture(scope="module")
def expert_rollout0(env0):
    from geocond.data.expert import run_expert

    return run_expert(env0, 0, seed=0)


def test_reset_step_observation(env0):
    obs = env0.reset(0, seed=0)
    assert env0.n_init_states == 50 and "akita black bowl" in env0.instruction
    assert env0.obj_name == "akita_black_bowl_1" and env0.goal_name == "plate_1"
    assert set(obs.images) == {"agentview", "wrist"}
    for img in obs.images.values():
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8 and img.std() > 1
    assert obs.proprio.shape == (8,) and obs.proprio.dtype == np.float32
    assert np.allclose(obs.proprio[:3], obs.ee_pos, atol=1e-6)
    for q in (obs.ee_quat, obs.obj_quat, obs.goal_quat):
        assert q.shape == (4,) and np.isclose(np.linalg.norm(q), 1.0)
    assert obs.t == 0 and not obs.success
    assert 0.85 < obs.obj_pos[2] < 0.95  # settled on the table
    z0 = obs.ee_pos[2]
    for _ in range(5):
        obs = env0.step(np.array([0, 0, -1.0, 0, 0, 0, -1]))
    assert obs.t == 5 and obs.ee_pos[2] < z0 - 0.05


def test_determinism_same_actions_same_poses(env0):
    actions = np.random.default_rng(0).uniform(-1, 1, (12, 7))
    runs = []
    for _ in range(2):
        env0.reset(3, seed=5)
        for a in actions:
            obs = env0.step(a)
        runs.append((obs.poses(), env0.get_state(), obs.images["agentview"]))
    assert np.array_equal(runs[0][0], runs[1][0]) and np.array_equal(runs[0][1], runs[1][1])
    assert np.array_equal(runs[0][2], runs[1][2])


def test_expert_solves_task0_and_stages(env0, expert_rollout0):
    from geocond.stages import StageTracker

    r = expert_rollout0
    assert r.success and r.steps < 200
    tr = StageTracker()
    for o in r.observations:
        tr.update(o)
    env0.set_state(r.states[-1])
    env0.step(r.actions[-1])
    tr.update(env0.observe(render=False))
    res = tr.result()
    assert res["reach"] and res["grasp"] and res["transport"] and res["place"]
    assert res["min_ee_obj_dist"] < 0.05


def test_stage_monotonicity_on_idle_episode(env0):
    from geocond.stages import StageTracker

    tr = StageTracker()
    tr.update(env0.reset(0, 0))
    for _ in range(3):
        tr.update(env0.step(np.array([0, 0, 0, 0, 0, 0, -1.0])))
    res = tr.result()
    assert not any(res[k] for k in ("reach", "grasp", "transport", "place"))
    assert res["min_ee_obj_dist"] > 0.1


def test_frame_relabel_real_scene(env0):
    """Relabeled observations of the *same* scene: relative features unchanged, absolute changed;
    mapped-back actions move the real EE as the policy intended in its frame."""
    from geocond.sim.frame import FrameRelabel

    fr = FrameRelabel(90.0)
    obs = [env0.reset(1, 0)]
    for _ in range(6):
        obs.append(env0.step(np.array([0.5, 0.3, -0.4, 0, 0, 0.2, -1])))
    poses = np.stack([o.poses() for o in obs])
    rposes = np.stack([fr.observation(o).poses() for o in obs])
    cmd = np.full(len(obs), -1.0)
    a, b = compute_features(poses, cmd), compute_features(rposes, cmd)
    assert np.allclose(a["g"], b["g"], atol=1e-9) and np.allclose(a["rel14"], b["rel14"], atol=1e-9)
    assert np.abs(rposes[:, :3] - poses[:, :3]).max() > 0.1
    ro = fr.observation(obs[-1])
    assert not np.allclose(ro.proprio[:6], obs[-1].proprio[:6], atol=1e-3)
    assert np.array_equal(ro.images["agentview"], obs[-1].images["agentview"])
    # a policy-frame +x action moves the relabeled EE along +x
    before = fr.observation(env0.observe(render=False)).ee_pos
    for _ in range(6):
        after = fr.observation(env0.step(fr.action_to_world(np.array([0.6, 0, 0, 0, 0, 0, -1.0])))).ee_pos
    d = after - before
    assert d[0] > 0.03 and abs(d[1]) < 0.3 * d[0], d


@pytest.mark.parametrize("d_cm", [5.0, 10.0])
def test_displacement(env0, d_cm):
    from geocond.sim.displace import DIAGONALS, displace_object

    for ep in (2, 3):  # on task 0 both need >1 attempt (plate/ramekin in the way) and succeed
        start = env0.reset(ep, 0).obj_pos.copy()
        disp = displace_object(env0, d_cm, ep)
        assert disp.valid and disp.attempts >= 2 and len(disp.reasons) == disp.attempts - 1
        obs = env0.observe(render=False)
        moved = obs.obj_pos[:2] - start[:2]
        assert abs(np.linalg.norm(moved) - d_cm / 100) < 0.005
        assert abs(disp.achieved_m - d_cm / 100) < 0.005
        direction = np.array(disp.direction)
        assert np.dot(moved / np.linalg.norm(moved), direction) > 0.99
        assert np.allclose(direction, DIAGONALS[(ep + disp.attempts - 1) % 4])
        assert env0.t == 0 and abs(obs.obj_pos[2] - start[2]) < 0.01


def test_every_shift_including_the_0cm_control_gets_the_same_settling(env0):
    from geocond.sim.displace import displace_object

    steps = []
    original = env0._ctl.step
    env0._ctl.step = lambda action: steps.append(1) or original(action)
    try:
        counts = {}
        for d_cm in (0.0, 5.0):
            env0.reset(2, 0)
            steps.clear()
            disp = displace_object(env0, d_cm, 2, settle_steps=5)
            assert disp.valid
            counts[d_cm] = len(steps)
    finally:
        env0._ctl.step = original
    assert counts[0.0] == counts[5.0] == 5 and env0.t == 0


@pytest.mark.parametrize("task", [4, 8])
def test_open_other_tasks(task):
    from geocond.data.expert import run_expert
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    env = LiberoTaskEnv(task, SimConfig(cameras=()))
    try:
        obs = env.reset(0, 0)
        assert obs.images == {} and env.obj_name == "akita_black_bowl_1" and not obs.success
        obs = env.step(np.zeros(7))
        assert obs.t == 1
        if task == 8:
            r = run_expert(env, 0, seed=0)
            assert r.success
    finally:
        env.close()


def test_decimated_rendering_changes_images_a_little_and_physics_not_at_all(env0):
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    full = LiberoTaskEnv(0, SimConfig(camera_size=32, render_max_faces=None))
    try:
        actions = np.random.default_rng(0).uniform(-0.5, 0.5, (6, 7))
        a, b = env0.reset(1, 0), full.reset(1, 0)
        for act in actions:
            a, b = env0.step(act), full.step(act)
            np.testing.assert_array_equal(a.poses(), b.poses())  # the physics model is untouched
        for cam in ("agentview", "wrist"):
            diff = np.abs(a.images[cam].astype(int) - b.images[cam].astype(int))
            assert 0 < diff.mean() < 8, (cam, diff.mean())  # the same scene, a little coarser
    finally:
        full.close()


def test_render_model_draws_large_visual_meshes_with_about_max_faces(env0):
    import mujoco

    from geocond.sim.render_meshes import render_model

    env0.reset(0, 0)
    model = env0.sim.model._model
    drawn = render_model(model, 5000)
    visual = [g for g in range(model.ngeom)
              if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and not model.geom_contype[g]
              and not model.geom_conaffinity[g]]
    largest = max(visual, key=lambda g: model.mesh_facenum[model.geom_dataid[g]])
    assert model.mesh_facenum[model.geom_dataid[largest]] > 40000  # a black bowl
    # texture seams are kept, so a mesh may stay a little above the target
    assert max(drawn.mesh_facenum[drawn.geom_dataid[g]] for g in visual) <= 1.2 * 5000
    assert drawn.mesh_facenum.sum() < 0.5 * model.mesh_facenum.sum()
    assert render_model(model, None) is model


def test_collision_geoms_are_not_drawn_as_robosuite_cameras_do_not(env0):
    import mujoco

    obs = env0.reset(0, 0)
    r = env0._get_renderer()
    option = mujoco.MjvOption()  # MuJoCo's defaults draw group 0 (collision geoms) too
    r.update_scene(env0.sim.data._data, camera="agentview", scene_option=option)
    with_collision = np.ascontiguousarray(r.render()[:, ::-1])
    assert np.abs(with_collision.astype(int) - obs.images["agentview"].astype(int)).mean() > 2


def test_view_culling_skips_geoms_outside_the_view_with_identical_images_and_physics(env0):
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    plain = LiberoTaskEnv(0, SimConfig(camera_size=32, view_cull=False))
    try:
        groups = env0.sim.model._model.geom_group.copy()
        a, b = env0.reset(2, 0), plain.reset(2, 0)
        for act in np.random.default_rng(1).uniform(-0.5, 0.5, (8, 7)):
            a, b = env0.step(act), plain.step(act)
            np.testing.assert_array_equal(env0.get_state(), plain.get_state())
            for cam in ("agentview", "wrist"):
                np.testing.assert_array_equal(a.images[cam], b.images[cam])
        # the wrist camera sees a part of the scene: the geoms outside it are left out of its scene
        drawn = {}
        for env in (env0, plain):
            r = env._get_renderer()
            env.render()  # the wrist camera is rendered last
            drawn[env is env0] = r.scene.ngeom
        assert drawn[True] <= drawn[False] - 10, drawn
        np.testing.assert_array_equal(env0.sim.model._model.geom_group, groups)  # the physics model is untouched
    finally:
        plain.close()


def test_view_culling_stands_aside_when_reflections_could_show_geoms_outside_the_view():
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    with LiberoTaskEnv(0, SimConfig(camera_size=16, reflections=True)) as env:
        env.reset(0, 0)
        assert not env._view_cull.enabled


def test_default_render_model_draws_under_a_quarter_of_the_visual_faces(env0):
    """A frame on llvmpipe costs what its vertices cost: the default budget keeps ~64k of 293k."""
    import mujoco

    from geocond.sim.configuration import SimConfig
    from geocond.sim.render_meshes import render_model

    model = env0.sim.model._model
    drawn = render_model(model, SimConfig().render_max_faces)
    visual = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
              and model.geom_group[g] == 1]
    faces = {m: sum(int(m.mesh_facenum[m.geom_dataid[g]]) for g in visual) for m in (model, drawn)}
    assert faces[model] > 250_000 and faces[drawn] < 0.25 * faces[model], faces




@pytest.fixture(scope="module")
def scene_cache_folder(tmp_path_factory):
    return tmp_path_factory.mktemp("scenes")


@pytest.fixture(autouse=True)
def bench_scene_cache(scene_cache_folder, monkeypatch):
    from geocond.sim.scene_cache import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(scene_cache_folder))  # not the user's cache; warm after the first build


def _states(env, actions) -> np.ndarray:
    env.reset(2, seed=3)
    states = [env.get_state()]
    for a in actions:
        env.step(a, render=False)
        states.append(env.get_state())
    return np.array(states)


def test_a_simulator_built_in_the_background_steps_bit_identically_to_one_built_here():
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv, build_in_background

    cfg = SimConfig(cameras=(), max_steps=30)
    actions = np.random.default_rng(1).uniform(-1, 1, (30, 7))
    with LiberoTaskEnv(0, cfg) as env:
        here = _states(env, actions)
    with build_in_background(0, cfg).result(timeout=900) as env:
        assert env.cfg == cfg
        there = _states(env, actions)
    assert np.array_equal(here, there)


def test_a_simulator_nobody_takes_is_closed_once_built():
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import build_in_background, close_when_built

    future = build_in_background(0, SimConfig(cameras=()))
    close_when_built(future)  # as a job does when loading its host failed
    env = future.result(timeout=900)
    deadline = time.monotonic() + 60  # the callback runs in the builder's thread, just after the result is set
    while env._ctl is not None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert env._ctl is None


def test_the_renderer_drops_the_shadow_map_no_light_casts_with_identical_images(env0):
    """LIBERO's lights cast no shadow: the render copy has no shadow map, and a renderer with
    MuJoCo's default map draws the same images."""
    import copy

    import mujoco

    obs = env0.reset(3, 0)
    model = env0.sim.model._model
    assert not np.any(model.light_castshadow) and model.vis.quality.shadowsize > 0
    assert env0._drawn.vis.quality.shadowsize == 0
    own_renderer, own_drawn = env0._renderer, env0._drawn
    with_map = copy.copy(own_drawn)
    with_map.vis.quality.shadowsize = model.vis.quality.shadowsize
    other = mujoco.Renderer(with_map, height=32, width=32, max_geom=2000)
    other.scene.flags[:] = own_renderer.scene.flags
    try:
        env0._renderer, env0._drawn = other, with_map
        images = env0.render()
    finally:
        env0._renderer, env0._drawn = own_renderer, own_drawn
        other.close()
    for cam in ("agentview", "wrist"):
        np.testing.assert_array_equal(images[cam], obs.images[cam])
