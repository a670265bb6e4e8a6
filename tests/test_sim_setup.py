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
