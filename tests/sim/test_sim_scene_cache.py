"""The compiled scene's cache (geocond.sim.scene_cache): a task built from its entry steps bit-identically
to one compiled afresh, and a corrupt, tampered, truncated or foreign entry is refused and rebuilt."""

import json

import numpy as np
import pytest

pytestmark = pytest.mark.sim

from geocond.sim import scene_cache  # noqa: E402
from geocond.sim.scene_cache import SceneCache, scene_key  # noqa: E402

# Two small scenes that differ (a foreign entry is one of the other's).
SCENE_A = '<mujoco><worldbody><body><freejoint/><geom size="0.1" mass="1"/></body></worldbody></mujoco>'
SCENE_B = SCENE_A.replace('size="0.1"', 'size="0.2"')


@pytest.fixture(autouse=True, scope="module")
def simulator_set_up():
    """MuJoCo picks its GL backend when first imported: after geocond set it (EGL), as a job does."""
    from geocond.sim.libero_setup import ensure_libero

    ensure_libero()


def _model_arrays(model) -> dict[str, np.ndarray]:
    """Every array of an ``MjModel`` (sizes, parameters, names, meshes, textures)."""
    out = {}
    for name in dir(model):
        if not name.startswith("_") and isinstance(value := getattr(model, name), np.ndarray):
            out[name] = value.copy()
    return out


def _assert_same_model(a, b):
    """``a`` and ``b``: models or their :func:`_model_arrays`."""
    arrays_a, arrays_b = (m if isinstance(m, dict) else _model_arrays(m) for m in (a, b))
    assert arrays_a.keys() == arrays_b.keys()
    for name, value in arrays_a.items():
        assert np.array_equal(value, arrays_b[name], equal_nan=True), name


def _rollout(env, actions):
    """States, successes and the last images of a reset and ``actions``, as the records see them."""
    obs = env.reset(3, seed=5)
    states, successes = [env.get_state()], [obs.success]
    for a in actions:
        obs = env.step(a)
        states.append(env.get_state())
        successes.append(obs.success)
    return np.array(states), successes, obs.images


def test_a_task_built_from_the_cache_steps_bit_identically_to_one_compiled_afresh(tmp_path, monkeypatch):
    import mujoco

    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    cfg = SimConfig(camera_size=32, max_steps=40)
    actions = np.random.default_rng(0).uniform(-1, 1, (40, 7))
    monkeypatch.setenv(scene_cache.CACHE_ENV, "off")
    mujoco.mj_clearCache(mujoco.mj_getCache())  # compiled as in a fresh process (whatever other tests compiled)
    np.random.seed(7)  # building a task resets it once, and that places the fixtures with NumPy's global RNG
    with LiberoTaskEnv(0, cfg) as env:
        fresh_model, fresh_xml = _model_arrays(env.sim.model._model), env.model_xml()  # as built
        fresh = _rollout(env, actions)
    monkeypatch.setenv(scene_cache.CACHE_ENV, str(tmp_path / "scenes"))
    with LiberoTaskEnv(0, cfg) as env:  # a cold cache: compiled and stored
        stored = sorted(p.name for p in (tmp_path / "scenes").iterdir())
    assert [p.rsplit(".", 1)[1] for p in stored] == ["json", "mjb"]

    def compile_scene(xml):
        raise AssertionError("the warm cache compiled the scene")

    monkeypatch.setattr(scene_cache, "compile_scene_afresh", compile_scene)
    np.random.seed(7)
    with LiberoTaskEnv(0, cfg) as env:  # a warm cache: loaded
        _assert_same_model(env.sim.model._model, fresh_model)
        assert env.model_xml() == fresh_xml  # a demo's model_file
        cached = _rollout(env, actions)
    assert np.array_equal(cached[0], fresh[0])  # every state of the rollout, bit for bit
    assert cached[1] == fresh[1]
    assert cached[2].keys() == fresh[2].keys() == {"agentview", "wrist"}
    for cam in fresh[2]:
        assert np.array_equal(cached[2][cam], fresh[2][cam])


def test_a_warm_entry_loads_the_model_a_cold_one_compiled_and_stored(tmp_path):
    cache = SceneCache(tmp_path, log=(lines := []).append)
    model, xml = cache.compile(SCENE_A)
    assert len(lines) == 1 and "stored" in lines[0]
    lines.clear()
    loaded = cache.load(scene_key(SCENE_A))
    assert loaded is not None and loaded[1] == xml and not lines
    _assert_same_model(loaded[0], model)
    assert "<mujoco" in xml and 'size="0.1"' in xml


@pytest.mark.parametrize("damage", ["flip a byte of the model", "truncate the model", "garble the header",
                                    "another MuJoCo's header", "another scene's model",
                                    "another scene's entry"])
def test_a_damaged_or_foreign_entry_is_refused_and_rebuilt(tmp_path, damage):
    cache = SceneCache(tmp_path, log=(lines := []).append)
    key = scene_key(SCENE_A)
    header_path, model_path = cache.paths(key)
    fresh, _ = cache.compile(SCENE_A)
    if damage == "flip a byte of the model":
        data = bytearray(model_path.read_bytes())
        data[len(data) // 2] ^= 0x01
        model_path.write_bytes(bytes(data))
    elif damage == "truncate the model":
        model_path.write_bytes(model_path.read_bytes()[:-8])
    elif damage == "garble the header":
        header_path.write_text("{not json")
    elif damage == "another MuJoCo's header":
        header_path.write_text(json.dumps({**json.loads(header_path.read_text()), "mujoco": "0.0.1"}))
    else:  # B's entry under A's name: its model, or its whole entry
        other_header, other_model = cache.paths(scene_key(SCENE_B))
        cache.compile(SCENE_B)
        other_model.replace(model_path)
        if damage == "another scene's entry":
            other_header.replace(header_path)
    lines.clear()
    assert cache.load(key) is None
    assert len(lines) == 1 and "refused" in lines[0], lines
    model, _ = cache.compile(SCENE_A)  # compiled anew, and the entry stored again
    _assert_same_model(model, fresh)
    lines.clear()
    again = cache.load(key)
    assert again is not None and not lines
    _assert_same_model(again[0], fresh)


def test_the_key_binds_the_xml_and_the_files_it_names(tmp_path):
    mesh = tmp_path / "part.stl"
    mesh.write_bytes(b"solid a\nendsolid a\n")
    xml = f'<mujoco><asset><mesh name="m" file="{mesh}"/></asset></mujoco>'
    key = scene_key(xml)
    assert scene_key(xml) == key and scene_key(xml.replace('name="m"', 'name="n"')) != key
    mesh.write_bytes(b"solid ab\nendsolid ab\n")  # the same path, other content
    assert scene_key(xml) != key


def test_a_cache_folder_that_cannot_be_written_only_costs_the_compile(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    cache = SceneCache(blocker / "scenes", log=(lines := []).append)
    model, _ = cache.compile(SCENE_A)
    assert model.ngeom == 1 and len(lines) == 1 and "cannot store" in lines[0]
    assert cache.load(scene_key(SCENE_A)) is None


def test_the_cache_folder_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(scene_cache.CACHE_ENV, "off")
    assert scene_cache.default_folder() is None
    monkeypatch.setenv(scene_cache.CACHE_ENV, str(tmp_path))
    assert scene_cache.default_folder() == tmp_path
    monkeypatch.delenv(scene_cache.CACHE_ENV)
    monkeypatch.setenv("GEOCOND_CACHE", str(tmp_path / "geocond"))  # geocond's cache folder
    assert scene_cache.default_folder() == tmp_path / "geocond/scenes"


def test_robosuite_compiles_through_the_cache_only_inside_the_block(tmp_path):
    from robosuite.environments import base

    stock = base.MjSim
    with scene_cache.compiling_through(SceneCache(tmp_path, log=lambda s: None)):
        sim = base.MjSim.from_xml_string(SCENE_A)
        assert sim.model.get_xml() == scene_cache.compile_scene(SCENE_A)[1]
    assert base.MjSim is stock
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".json", ".mjb"]
