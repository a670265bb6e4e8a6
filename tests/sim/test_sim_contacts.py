"""geocond.sim.contacts against robosuite's own ``check_contact``: the same answer for every pair of
the scene's objects and fixtures (and names, unknown names, "any other geom") in every state of a
successful scripted demonstration and of a random rollout, and so the same LIBERO success."""

import numpy as np
import pytest

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def env0():
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    env = LiberoTaskEnv(0, SimConfig(cameras=()))
    yield env
    env.close()


def _groups(raw) -> list:
    """Every object and fixture model, one geom name, and a list with a name no geom has."""
    models = list(raw.objects_dict.values()) + list(raw.fixtures_dict.values())
    some_geom = models[0].contact_geoms[0]
    return models + [some_geom, [some_geom, "no such geom"]]


def _answers(raw, check) -> list[bool]:
    """Every group against every group and against "any other geom" (None)."""
    groups = _groups(raw)
    return [bool(check(a, b)) for a in groups for b in groups + [None]]


def _robosuites(raw):
    from robosuite.environments.base import MujocoEnv

    return lambda a, b: MujocoEnv.check_contact(raw, a, b)


def _states_with_robosuites_answers(env, states) -> tuple[int, int]:
    """Compares both checks and both successes in every state; returns (true answers, successes)."""
    from geocond.sim.contacts import ContactCheck

    raw = env.raw
    assert isinstance(raw.check_contact, ContactCheck)  # what LIBERO's object states call
    n_true = n_success = 0
    for state in states:
        env.set_state(state, render=False)
        ours = _answers(raw, raw.check_contact)
        assert ours == _answers(raw, _robosuites(raw))
        success = env._ctl.check_success()
        ours_check = raw.check_contact
        del raw.check_contact  # robosuite's method again
        try:
            assert env._ctl.check_success() == success
        finally:
            raw.check_contact = ours_check
        n_true += sum(ours)
        n_success += bool(success)
    return n_true, n_success


def test_contact_check_answers_as_robosuite_along_a_successful_demonstration(env0):
    from geocond.data.expert import run_expert

    demo = run_expert(env0, 0, seed=0, extra_success_steps=5)
    assert demo.success
    n_true, n_success = _states_with_robosuites_answers(env0, demo.states[::3])
    assert n_true > 0 and n_success > 0  # contacts, and the goal's "On", were seen


def test_contact_check_answers_as_robosuite_over_a_random_rollout(env0):
    rng = np.random.default_rng(3)
    env0.reset(2, seed=2)
    states = []
    for _ in range(60):
        env0.step(rng.uniform(-1, 1, 7), render=False)
        states.append(env0.get_state())
    n_true, _ = _states_with_robosuites_answers(env0, states[::2])
    assert n_true > 0


def test_contact_check_reindexes_a_model_rebuilt_from_xml(env0):
    """A model rebuilt from XML (a new sim, new geom ids) is indexed again before it is checked."""
    check = env0.raw.check_contact
    env0.reset(0, seed=0)
    check(env0.raw.objects_dict[env0.obj_name])
    old_model = check._model
    env0._ctl.reset_from_xml_string(env0.model_xml())
    env0.reset(0, seed=0)
    assert env0.sim.model is not old_model
    assert _answers(env0.raw, env0.raw.check_contact) == _answers(env0.raw, _robosuites(env0.raw))
    assert check._model is env0.sim.model
