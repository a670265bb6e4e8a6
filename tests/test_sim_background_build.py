"""A task's simulator built in a thread of its own (geocond.sim.env.build_in_background: how an evaluation
job builds its first task's while the host loads) steps bit-identically to one built in the caller's
thread, and one nobody takes is closed once it is built."""

import time

import numpy as np
import pytest

pytestmark = pytest.mark.sim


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
