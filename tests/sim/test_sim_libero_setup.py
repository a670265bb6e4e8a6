"""LIBERO config writing (no prompt, absolute paths, our assets)."""

from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.sim


def test_write_config(tmp_path, monkeypatch):
    from geocond.sim.libero_setup import assets_dir, write_config

    monkeypatch.setenv("LIBERO_CONFIG_PATH", str(tmp_path / "cfg"))
    path = write_config()
    assert path == (tmp_path / "cfg" / "config.yaml").resolve()
    cfg = yaml.safe_load(path.read_text())
    assert set(cfg) == {"benchmark_root", "bddl_files", "init_states", "datasets", "assets"}
    assert all(Path(v).is_absolute() for v in cfg.values())
    assert Path(cfg["assets"]) == assets_dir() and (assets_dir() / "scenes").is_dir()
    assert (Path(cfg["bddl_files"]) / "libero_spatial").is_dir()
    mtime = path.stat().st_mtime_ns
    write_config()  # unchanged content is not rewritten
    assert path.stat().st_mtime_ns == mtime


def test_ensure_libero_pins_assets():
    import os

    from geocond.sim.libero_setup import assets_dir, ensure_libero

    ensure_libero()
    import libero.libero as ll

    assert os.environ["MUJOCO_GL"]
    assert Path(ll.get_assets_path()) == assets_dir()
    assert Path(ll.get_libero_path("assets")) == assets_dir()


def test_each_installation_gets_its_own_libero_config(tmp_path, monkeypatch):
    """Two checkouts running at once must not rewrite each other's asset paths."""
    from geocond.sim import libero_setup

    monkeypatch.delenv("LIBERO_CONFIG_PATH", raising=False)
    monkeypatch.setattr(libero_setup, "DEFAULT_CONFIG_DIR", tmp_path)
    mine = libero_setup.write_config()
    assert mine.parent.parent == tmp_path.resolve()
    other = dict(libero_setup.config_paths(), assets="/elsewhere/assets")
    monkeypatch.setattr(libero_setup, "config_paths", lambda: other)
    theirs = libero_setup.write_config()
    assert theirs.parent != mine.parent and mine.is_file()
    assert yaml.safe_load(mine.read_text())["assets"] == str(libero_setup.assets_dir())
