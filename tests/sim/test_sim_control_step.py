"""The split control step (geocond.sim.control_step) against robosuite's own ``env.step``: the same
MuJoCo state to the bit after every control step, over long random rollouts with resets in
between and over the scripted expert's demonstrations, and a one-ulp change is caught."""

import numpy as np
import pytest

pytestmark = pytest.mark.sim


def _make(task: int, control_step: str):
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    return LiberoTaskEnv(task, SimConfig(cameras=()), control_step=control_step)


@pytest.fixture(scope="module")
def pair0():
    """Task 0 stepped by robosuite's env.step and by the split step."""
    stock, split = _make(0, "robosuite"), _make(0, "split")
    yield stock, split
    stock.close()
    split.close()


def _state(env) -> dict[str, np.ndarray]:
    """What the next step starts from: MuJoCo's whole integration state (time, qpos, qvel, act,
    warm start, ctrl, applied forces, mocap, ...), the named parts again, and the controller's,
    gripper's and environment's state that carries from one control step to the next."""
    import mujoco

    m, d = env.sim.model._model, env.sim.data._data
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    full = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, full, spec)
    robot = env.raw.robots[0]
    c = robot.controller
    return {"integration state": full, "qpos": d.qpos.copy(), "qvel": d.qvel.copy(), "act": d.act.copy(),
            "ctrl": d.ctrl.copy(), "qacc_warmstart": d.qacc_warmstart.copy(), "goal_pos": np.array(c.goal_pos),
            "goal_ori": np.array(c.goal_ori), "ee_pos": np.array(c.ee_pos), "mass_matrix": np.array(c.mass_matrix),
            "torques": np.array(robot.torques), "gripper command": np.array(robot.gripper.current_action),
            "clock": np.array([env.raw.timestep, env.raw.cur_time, float(c.new_update), float(env.raw.done)])}


def _differences(a, b) -> list[str]:
    """Every part of the two environments' states that is not bit-identical, with its largest gap."""
    sa, sb = _state(a), _state(b)
    return [f"{k}: max |diff| {np.abs(sa[k] - sb[k]).max() if sa[k].shape == sb[k].shape else 'shape'}"
            for k in sa if not (sa[k].shape == sb[k].shape and np.array_equal(sa[k], sb[k]))]


def _random_actions(seed: int, n: int) -> np.ndarray:
    """Actions beyond [-1, 1] (LiberoTaskEnv clips them), some without rotation (robosuite keeps the
    goal orientation then), the gripper flipping every 5 to 19 steps."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.3, 1.3, (n, 7))
    actions[::5, 3:6] = 0.0
    signs = np.repeat([(-1.0) ** i for i in range(n)], rng.integers(5, 20, n))[:n]
    actions[:, 6] = signs * rng.uniform(0.2, 1.3, n)
    return actions


def _rollout_alike(stock, split, actions, resets=()) -> None:
    """Step both environments through ``actions`` (resetting both at the steps in ``resets``, each
    with its own settling steps), asserting bit-identical states and successes after every step."""
    for t, a in enumerate(actions):
        if t in resets:
            init_state, seed = resets[t]
            o1, o2 = stock.reset(init_state, seed), split.reset(init_state, seed)
            assert not _differences(stock, split), f"after reset({init_state}, {seed}): {_differences(stock, split)}"
            assert np.array_equal(o1.poses(), o2.poses())
        o1, o2 = stock.step(a, render=False), split.step(a, render=False)
        problems = _differences(stock, split)
        assert not problems, f"step {t}: {problems}"
        assert o1.success == o2.success and np.array_equal(o1.poses(), o2.poses()), f"step {t}"


def test_split_step_is_robosuites_step_to_the_bit_over_a_random_rollout(pair0):
    stock, split = pair0
    from geocond.sim.control_step import SplitStep

    assert isinstance(split._control_step, SplitStep) and not isinstance(stock._control_step, SplitStep)
    stock.reset(0, 0)
    split.reset(0, 0)
    _rollout_alike(stock, split, _random_actions(0, 300), resets={150: (7, 3)})


@pytest.mark.parametrize("task", [4, 8])
def test_split_step_is_robosuites_step_to_the_bit_on_other_tasks(task):
    stock, split = _make(task, "robosuite"), _make(task, "split")
    try:
        stock.reset(0, 1)
        split.reset(0, 1)
        _rollout_alike(stock, split, _random_actions(task, 300), resets={200: (5, 9)})
    finally:
        stock.close()
        split.close()


def test_split_step_records_the_experts_demonstrations_to_the_bit(pair0):
    """The scripted expert acts on what it observes, so a state that differed anywhere would change
    its actions: both environments record the same demonstrations, to the bit. Replayed from a
    demonstration's first frame (as the fit check starts an episode: a fresh controller, whose first
    substep runs on the kinematics it cached when it was built), both steps again agree."""
    from geocond.data.expert import run_expert

    stock, split = pair0
    for init_state in (0, 1):
        a, b = run_expert(stock, init_state, seed=init_state), run_expert(split, init_state, seed=init_state)
        assert a.success and b.success and a.steps == b.steps > 50
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.states, b.states)
        assert np.array_equal(np.stack([o.poses() for o in a.observations]),
                              np.stack([o.poses() for o in b.observations]))
        assert not _differences(stock, split)
        for env in (stock, split):
            env.start_from_state(a.states[0], init_state_id=init_state, seed=init_state)
        assert not _differences(stock, split)
        _rollout_alike(stock, split, a.actions)


def test_split_step_follows_a_rebuilt_scene(pair0):
    """An official demonstration's scene is rebuilt from its XML (a new model, data, robot and
    controller): the split step binds to the new ones, and the two steps still agree."""
    from geocond.data.expert import run_expert

    stock, split = pair0
    rollout = run_expert(stock, 3, seed=3, max_steps=30)
    assert np.array_equal(run_expert(split, 3, seed=3, max_steps=30).states, rollout.states)
    xml = stock.model_xml()
    before = split.sim.model._model
    models = []
    for env in (stock, split):
        env.start_from_state(rollout.states[0], model_file=xml, seed=3)
        models.append(env.sim.model._model)
    assert not _differences(stock, split)
    _rollout_alike(stock, split, rollout.actions)
    assert models[1] is not before and split._control_step._b.model is models[1]


def test_a_one_ulp_change_in_the_controller_is_caught(pair0, monkeypatch):
    """The comparison above is sharp: a goal one ulp off in one control step shows in the state
    right after it."""
    stock, split = pair0
    stock.reset(2, 0)
    split.reset(2, 0)
    actions = _random_actions(5, 6)
    controller = split.raw.robots[0].controller
    original, calls = controller.set_goal, []

    def one_ulp_off(*args, **kwargs):
        original(*args, **kwargs)
        calls.append(1)
        if len(calls) == 4:  # the 4th step's goal
            controller.goal_pos[0] = np.nextafter(controller.goal_pos[0], np.inf)

    monkeypatch.setattr(controller, "set_goal", one_ulp_off)
    first_difference = None
    for t, a in enumerate(actions):
        stock.step(a, render=False)
        split.step(a, render=False)
        if _differences(stock, split) and first_difference is None:
            first_difference = t
    assert first_difference == 3, first_difference


def test_neither_step_draws_from_numpys_global_random_state(pair0):
    """LIBERO's placement samplers draw from NumPy's global RNG: the observables and reward the split
    step leaves out must not have drawn from it either."""
    stock, split = pair0
    for env in (stock, split):
        env.reset(0, 0)
        before = np.random.get_state()[1].copy()
        for a in _random_actions(1, 3):
            env.step(a, render=False)
        assert np.array_equal(np.random.get_state()[1], before)


def test_unknown_control_step_and_unsupported_controller_are_refused(pair0, monkeypatch):
    from geocond.errors import GeocondError, InputError
    from geocond.sim.control_step import SplitStep, make_control_step

    stock, split = pair0
    with pytest.raises(InputError, match="control_step: 'fast'; expected one of split, robosuite"):
        make_control_step("fast", split.raw)
    split.reset(0, 0)
    monkeypatch.setattr(split.raw.robots[0].controller, "uncoupling", False)
    with pytest.raises(GeocondError, match=r"controller.uncoupling = False \(expected True\)"):
        SplitStep(split.raw)(np.zeros(7))


def test_an_unstable_simulation_warns_through_logging_and_writes_no_log_file(pair0, tmp_path, monkeypatch, caplog):
    """MuJoCo's warnings reach Python's logging instead of MuJoCo's MUJOCO_LOG.TXT in the working
    directory (a job never writes outside its outputs)."""
    import logging

    stock, split = pair0
    monkeypatch.chdir(tmp_path)
    split.reset(0, 0)
    split.sim.data.qvel[0] = 1e12
    with caplog.at_level(logging.WARNING, logger="mujoco"):
        split.step(np.zeros(7), render=False)
    assert any("Nan, Inf or huge value in QVEL" in r.getMessage() for r in caplog.records), caplog.records
    assert list(tmp_path.iterdir()) == []


def test_robosuite_with_its_numba_turned_off_is_refused(pair0, monkeypatch):
    """Without numba robosuite's controller runs numpy code, which rounds otherwise than the
    compiled functions the split step calls."""
    from geocond.errors import GeocondError
    from geocond.sim import control_step

    stock, split = pair0
    split.reset(0, 0)
    monkeypatch.setattr(control_step, "opspace_matrices", control_step.opspace_matrices.py_func)
    with pytest.raises(GeocondError, match=r"robosuite's numba functions not compiled \(robosuite.macros.ENABLE_NUMBA"):
        control_step.SplitStep(split.raw)(np.zeros(7))
