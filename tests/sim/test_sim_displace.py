"""Layout placements (geocond.sim.displace): which directions are tried, in which order, and what a
placement no direction allows records. The states named here were measured with
``bench/probe_placements.py`` (LIBERO-Spatial task 4, the bowl in the top drawer; cameras off)."""

import numpy as np
import pytest

from geocond.sim import displace
from geocond.sim.displace import AXES, DIAGONALS, directions, displace_object


@pytest.fixture(scope="module")
def env4():
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    env = LiberoTaskEnv(4, SimConfig(cameras=()))
    yield env
    env.close()


def test_the_diagonals_come_first_in_the_per_episode_order_then_16_directions_cover_the_circle():
    for ep in range(9):
        order = directions(ep)
        for k in range(4):
            assert order[k] is DIAGONALS[(ep + k) % 4]  # the very same vectors, bit for bit
        angles = sorted(round(float(np.degrees(np.arctan2(d[1], d[0]))) % 360, 6) for d in order)
        assert angles == pytest.approx(list(22.5 * np.arange(16)))
        assert all(np.isclose(np.linalg.norm(d), 1.0) for d in order)
        assert [d.tolist() for d in order[4:8]] == [AXES[(ep + k) % 4].tolist() for k in range(4)]


@pytest.mark.sim
def test_a_placement_every_diagonal_rejects_is_made_on_an_axis(env4):
    # Task 4, initial state 28, 5 cm: all four diagonals push the bowl into the drawer's walls;
    # the first axis of its order (+x) gives a clean placement.
    start = env4.reset(28, seed=0).obj_pos.copy()
    disp = displace_object(env4, 5.0, 28)
    assert disp.valid and disp.attempts == 5 and len(disp.reasons) == 4
    for reason, diagonal in zip(disp.reasons, [DIAGONALS[(28 + k) % 4] for k in range(4)]):
        assert reason.startswith(f"dir {tuple(np.round(diagonal, 3))}:")
    assert disp.direction == (1.0, 0.0)
    moved = env4.observe(render=False).obj_pos[:2] - start[:2]
    assert abs(moved[0] - 0.05) < 0.005 and abs(moved[1]) < 0.005
    assert abs(disp.achieved_m - 0.05) < 0.005 and env4.t == 0


@pytest.mark.sim
@pytest.mark.parametrize("episode", [6, 24])  # accepted by its 4th / 2nd diagonal
def test_a_placement_a_diagonal_accepts_is_the_one_the_diagonals_alone_make(env4, episode, monkeypatch):
    runs = []
    for rings in ((DIAGONALS,), displace.RINGS):  # the diagonals alone: the placement before more rings
        with monkeypatch.context() as m:
            m.setattr(displace, "RINGS", rings)
            env4.reset(episode, seed=0)
            disp = displace_object(env4, 5.0, episode)
            runs.append((disp.to_dict(), env4.get_state(), env4.observe(render=False).poses()))
    (a, state_a, poses_a), (b, state_b, poses_b) = runs
    assert a["valid"] and a["attempts"] == {6: 4, 24: 2}[episode]
    assert np.allclose(a["direction"], DIAGONALS[(episode + a["attempts"] - 1) % 4], atol=0)
    assert a == b and np.array_equal(state_a, state_b) and np.array_equal(poses_a, poses_b)


@pytest.mark.sim
def test_no_direction_gives_a_clean_10cm_placement_in_the_drawer_and_the_scene_stays_as_it_was(env4):
    start = env4.reset(0, seed=0)
    state = env4.get_state()
    disp = displace_object(env4, 10.0, 0)
    assert not disp.valid and disp.attempts == len(directions(0)) == 16 and len(disp.reasons) == 16
    assert all("penetrates wooden_cabinet_1_main" in r for r in disp.reasons)
    d = disp.to_dict()
    assert d["valid"] is False and d["direction"] == [0.0, 0.0] and d["achieved_m"] == 0.0
    assert np.array_equal(env4.get_state(), state) and env4.t == 0
    assert np.allclose(env4.observe(render=False).obj_pos, start.obj_pos, atol=1e-9)
