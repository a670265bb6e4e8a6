"""No writer follows a link someone placed: links planted at every temporary name a writer once used
(``checkpoint.pt.tmp``, ``<cell>.jsonl.tmp``, ...) and at its final names, pointing outside the
folder it was given, leave what they point to untouched; the writer replaces a link at a final name
by its own file. The names it keeps open (a lock, the partial records) and the folders it writes in
are refused when they are links, naming them. A dangling ``--out`` link is named with its target,
and ``--out`` as a link to a folder on another file system works."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from geocond.cli import main as cli_main
from geocond.errors import InputError
from geocond.files import replacing, write_with


class Decoys:
    """Files and folders outside the writer's folder, and links to them (or to names there that do
    not exist yet) planted inside it; :meth:`assert_untouched` checks nothing outside changed."""

    def __init__(self, tmp_path: Path):
        self.root = tmp_path / "outside"
        self.root.mkdir()
        self.links: list[Path] = []
        self._before = None

    def plant(self, link: Path, kind: str = "file") -> Path:
        """A link at ``link`` to a new decoy: ``file`` (holding text), ``folder`` or ``nothing``."""
        target = self.root / f"decoy{len(self.links)}-{link.name}"
        if kind == "file":
            target.write_text("outside: must stay as it is")
        elif kind == "folder":
            target.mkdir()
            (target / "keep.txt").write_text("outside: must stay as it is")
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(target)
        self.links.append(link)
        return link

    def snapshot(self) -> dict:
        return {str(p.relative_to(self.root)): p.read_bytes() if p.is_file() else "folder"
                for p in sorted(self.root.rglob("*"))}

    def freeze(self) -> None:
        self._before = self.snapshot()

    def assert_untouched(self) -> None:
        assert self.snapshot() == self._before, "a writer wrote through a planted link, outside its folder"


def assert_own_file(path: Path) -> None:
    assert path.is_file() and not path.is_symlink(), f"{path}: expected the writer's own file, not a link"


def temporaries(folder: Path) -> list[str]:
    """Files a writer left behind in ``folder`` (hidden or ``.tmp`` names that are not planted links)."""
    return sorted(p.name for p in folder.rglob("*") if (".tmp" in p.name or p.name.startswith("."))
                  and not p.is_symlink() and p.name != ".geocond-train.lock")


# ---------------------------------------------------------------- the one way to write a file
def test_a_library_that_writes_by_path_gets_a_fresh_file_in_the_targets_folder(tmp_path):
    """What torch.save, h5py, np.savez, savefig ... are handed: an existing regular file (so no link),
    beside the target, with its suffix (np.savez and savefig choose by it)."""
    target = tmp_path / "out" / "arrays.npz"
    target.parent.mkdir()
    seen = {}

    def save(path: Path) -> str:
        seen.update(parent=path.parent, suffix=path.suffix, link=path.is_symlink(), file=path.is_file())
        np.savez(path, a=np.arange(3))
        return "result"

    assert write_with(target, save) == "result"
    assert seen == {"parent": target.parent, "suffix": ".npz", "link": False, "file": True}
    assert np.load(target)["a"].tolist() == [0, 1, 2] and os.listdir(target.parent) == ["arrays.npz"]


def test_a_failed_write_leaves_no_temporary_and_the_old_file(tmp_path):
    target = tmp_path / "summary.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with replacing(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["summary.json"]


def test_written_files_and_folders_get_the_permissions_open_and_mkdir_give(tmp_path):
    """mkstemp and mkdtemp make private files and folders; a shared results folder needs the usual ones."""
    import stat

    from geocond.files import replacing_folder, write_text

    mask = os.umask(0o022)
    os.umask(mask)
    write_text(tmp_path / "summary.json", "{}")
    with replacing_folder(tmp_path / "policy") as fresh:
        write_text(fresh / "config.json", "{}")
    assert stat.S_IMODE((tmp_path / "summary.json").stat().st_mode) == 0o666 & ~mask
    assert stat.S_IMODE((tmp_path / "policy").stat().st_mode) == 0o777 & ~mask
    assert sorted(os.listdir(tmp_path)) == ["policy", "summary.json"]


# ---------------------------------------------------------------- geocond train
TRAIN = {"steps": 4, "batch_size": 2, "lr": 1e-3, "warmup_steps": 1, "log_every": 2, "checkpoint_every": 2}


@pytest.fixture
def training_files(tmp_path, monkeypatch):
    """Demos -> manifest -> a state policy's frame cache (no simulator, no vision features)."""
    from fixtures.demos import demos_manifest_and_cache

    monkeypatch.chdir(tmp_path)
    return demos_manifest_and_cache(tmp_path)


def train(manifest, cache, out) -> int:
    settings = json.dumps({"backbone": {"source": "tiny"}, "train": TRAIN, "policy": {"chunk": 2}})
    return cli_main(["train", "--policy", "state-rel", "--seed", "0", "--manifest", str(manifest), "--cache",
                     str(cache), "--settings", settings, "--device", "cpu", "--out", str(out)])


def test_training_writes_nothing_through_links_planted_in_its_out(training_files, tmp_path):
    """Before: torch.save and write_text followed checkpoint.pt.tmp and checkpoint.json.tmp, and
    summary.json, curve.tsv and policy/ were written through links at their names."""
    manifest, cache = training_files
    out = tmp_path / "run"
    decoys = Decoys(tmp_path)
    for name in ("checkpoint.pt.tmp", "checkpoint.json.tmp", "summary.json"):
        decoys.plant(out / name)
    decoys.plant(out / "curve.tsv", "nothing")
    decoys.plant(out / "policy", "folder")
    decoys.freeze()
    assert train(manifest, cache, out) == 0
    decoys.assert_untouched()
    for name in ("summary.json", "curve.tsv", "policy/config.json", "policy/model.safetensors"):
        assert_own_file(out / name)
    assert not (out / "policy").is_symlink()
    assert json.loads((out / "summary.json").read_text())["steps"] == TRAIN["steps"]
    assert temporaries(out) == []


def test_a_link_at_the_training_lock_is_refused_naming_it(tmp_path, capsys):
    """Before: the lock file was opened for appending through the link, creating its target."""
    out = tmp_path / "run"
    decoys = Decoys(tmp_path)
    lock = decoys.plant(out / ".geocond-train.lock", "nothing")
    decoys.freeze()
    assert cli_main(["train", "--policy", "c0", "--seed", "0", "--manifest", "m.json", "--cache", "c.h5",
                     "--out", str(out)]) == 2
    assert f"{lock}: is a link (to {os.readlink(lock)})" in capsys.readouterr().err
    decoys.assert_untouched()


# ---------------------------------------------------------------- geocond evaluate's cell files
def test_an_evaluation_cell_writes_nothing_through_links_planted_beside_it(tmp_path):
    """Before: the records, the trajectories and each episode's chunk went through fixed ``.tmp`` names."""
    from fixtures.cells import provenance, record, trajectory
    from geocond.evaluate.partial import CellOutput

    out = tmp_path / "cell" / "task0.jsonl"
    decoys = Decoys(tmp_path)
    records = [record(e, provenance()) for e in (0, 1)]
    probe = CellOutput(out, lambda s: None)
    for rec in records:
        decoys.plant(probe.chunk_path(rec.identity).with_name(probe.chunk_path(rec.identity).name + ".tmp"))
    for name in ("task0.jsonl.tmp", "task0.traj.npz.tmp", "task0.traj.npz"):
        decoys.plant(out.with_name(name))
    decoys.plant(out, "nothing")
    decoys.freeze()
    with CellOutput(out, lambda s: None) as cell:
        for rec in records:
            cell.append(rec, trajectory(fill=rec.episode))
        cell.complete(records, [trajectory(fill=r.episode) for r in records])
    decoys.assert_untouched()
    assert_own_file(out)
    assert_own_file(out.with_name("task0.traj.npz"))
    assert len(out.read_text().splitlines()) == 2


def test_a_link_at_a_cells_partial_records_or_chunk_folder_is_refused_naming_it(tmp_path):
    """Before: records were appended through a link at ``.partial``, chunks written into a linked folder."""
    from fixtures.cells import provenance, record, trajectory
    from geocond.evaluate.partial import CellOutput

    out = tmp_path / "cell" / "task0.jsonl"
    decoys = Decoys(tmp_path)
    partial = decoys.plant(out.with_name("task0.jsonl.partial"))
    decoys.freeze()
    with pytest.raises(InputError, match=f"{partial}: is a link"):
        with CellOutput(out, lambda s: None):
            pass
    partial.unlink()
    chunks = decoys.plant(out.with_name("task0.jsonl.partial.traj"), "folder")
    decoys.freeze()
    with pytest.raises(InputError, match=f"{chunks}: is a link"):
        with CellOutput(out, lambda s: None) as cell:
            cell.append(record(0, provenance()), trajectory())
    decoys.assert_untouched()


# ---------------------------------------------------------------- geocond analyze and trajectories
def main_records(path: Path) -> Path:
    from fixtures.analysis_records import grid, write

    return write(path, grid())


def test_analyze_replaces_links_at_its_names_and_refuses_a_linked_folder(tmp_path, capsys):
    """Before: the tables were written into a linked tables/ folder, outside --out."""
    records = main_records(tmp_path / "r.jsonl")
    out = tmp_path / "analysis"
    decoys = Decoys(tmp_path)
    tables = decoys.plant(out / "tables", "folder")
    decoys.freeze()
    assert cli_main(["analyze", str(records), "--out", str(out), "--no-contrasts"]) == 2
    assert f"{tables}: is a link (to {os.readlink(tables)})" in capsys.readouterr().err
    assert sorted(os.listdir(out)) == ["tables"]  # nothing changed
    decoys.assert_untouched()
    tables.unlink()
    for name in ("summary.json", "tables/main.tex", "figures/stages.png"):
        decoys.plant(out / name)
    decoys.freeze()
    assert cli_main(["analyze", str(records), "--out", str(out), "--no-contrasts"]) == 0
    decoys.assert_untouched()
    for name in ("summary.json", "tables/main.tex", "figures/stages.png"):
        assert_own_file(out / name)
    assert sorted(os.listdir(out)) == ["figures", "summary.json", "tables"]


def test_trajectory_figures_replace_links_at_their_names(tmp_path):
    """Before: savefig wrote through a link at a figure's name."""
    from fixtures.trajectories import line, rec, write_cell

    write_cell(tmp_path / "eval" / "main.jsonl", [rec("main", "c0", 0, 0, 3, True)], [line((0.0, 0.1))])
    write_cell(tmp_path / "eval" / "frame.jsonl", [rec("frame", "state-abs", 0, 0, 2, True, level=a) for a in (0, 90)],
               [line((0.0, 0.1)), line((0.1, 0.1))])
    out = tmp_path / "figures"
    decoys = Decoys(tmp_path)
    decoys.plant(out / "c0_task0.png")
    decoys.plant(out / "frame.png", "nothing")
    decoys.freeze()
    assert cli_main(["trajectories", str(tmp_path / "eval"), "--out", str(out)]) == 0
    decoys.assert_untouched()
    assert_own_file(out / "c0_task0.png")
    assert_own_file(out / "frame.png")


# ---------------------------------------------------------------- the data and model files
def test_demos_cache_manifest_and_lock_writers_write_nothing_through_links(tmp_path, monkeypatch):
    """Before: demos and caches went through ``NAME.tmp``; the manifest and the lock through their names."""
    from fixtures.demos import cache_for, write_fake
    from geocond.data.manifest import make_manifest, write_demo_lock

    monkeypatch.chdir(tmp_path)
    decoys = Decoys(tmp_path)
    for name in ("demos/task0.hdf5.tmp", "cache/task0.h5.tmp", "cache/task0.h5", "manifest.json", "demos.lock.json"):
        decoys.plant(tmp_path / name)
    decoys.freeze()
    write_fake(tmp_path / "demos" / "task0.hdf5", 0, 4, np.random.default_rng(0))
    make_manifest(["demos/task0.hdf5"], 2, 5, seed=0, out=tmp_path / "manifest.json")
    cache_for(tmp_path / "manifest.json", tmp_path / "cache" / "task0.h5")
    write_demo_lock(tmp_path / "demos.lock.json", [tmp_path / "demos" / "task0.hdf5"])
    decoys.assert_untouched()
    for name in ("demos/task0.hdf5", "cache/task0.h5", "manifest.json", "demos.lock.json"):
        assert_own_file(tmp_path / name)
    assert temporaries(tmp_path / "demos") == temporaries(tmp_path / "cache") == []


def test_vision_features_write_nothing_through_a_link_at_their_temporary(tmp_path, monkeypatch):
    """Before: ``OUT.tmp<pid>``, a name anyone can predict."""
    from fixtures.demos import TINY, cache_for, write_fake
    from geocond.data.manifest import make_manifest

    monkeypatch.chdir(tmp_path)
    write_fake(tmp_path / "demos" / "task0.hdf5", 0, 4, np.random.default_rng(0))
    make_manifest(["demos/task0.hdf5"], 2, 5, seed=0, out=tmp_path / "manifest.json")
    cache = cache_for(tmp_path / "manifest.json", tmp_path / "cache.h5")
    out = tmp_path / "vision" / "task0.h5"
    decoys = Decoys(tmp_path)
    decoys.plant(out.with_name(f"task0.h5.tmp{os.getpid()}"))
    decoys.plant(out, "nothing")
    decoys.freeze()
    assert cli_main(["vision-features", "--cache", str(cache), "--settings", TINY, "--out", str(out)]) == 0
    decoys.assert_untouched()
    assert_own_file(out)


def test_a_random_checkpoint_is_built_in_a_fresh_folder(tmp_path):
    """Before: built in ``.OUT.tmp<pid>``: a link there received the whole checkpoint."""
    out = tmp_path / "ckpt"
    decoys = Decoys(tmp_path)
    decoys.plant(tmp_path / f".ckpt.tmp{os.getpid()}", "folder")
    decoys.freeze()
    assert cli_main(["checkpoint", "--arch", "tiny", "--dtype", "float32", "--out", str(out)]) == 0
    decoys.assert_untouched()
    assert out.is_dir() and not out.is_symlink()
    assert_own_file(out / "config.json")


def test_the_simulators_caches_write_nothing_through_links_at_their_temporaries(tmp_path, monkeypatch):
    """Before: LIBERO's ``config.tmp<pid>`` and the decimated meshes' ``<hash>.<pid>.tmp.npz``."""
    from geocond.sim import libero_setup, render_meshes

    decoys = Decoys(tmp_path)
    config_dir = tmp_path / "libero"
    decoys.plant(config_dir / f"config.tmp{os.getpid()}")
    decoys.plant(config_dir / "config.yaml", "nothing")
    # a folded plane of 800 triangles: decimated to 50
    n = 21
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    vert = np.stack([xs.ravel(), ys.ravel(), 0.1 * np.sin(6 * xs.ravel())], axis=1).astype(np.float32)
    quads = [(i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1) for i in range(n - 1) for j in range(n - 1)]
    face = np.array([t for a, b, c, d in quads for t in ((a, b, c), (b, d, c))], np.int32)
    mesh = {"vert": vert, "face": face, "normal": np.tile([[0, 0, 1]], (len(vert), 1)).astype(np.float32),
            "facenormal": face.copy()}
    cache_dir = tmp_path / "meshes"
    monkeypatch.setattr(render_meshes, "CACHE_DIR", cache_dir)
    import hashlib

    h = hashlib.sha256(b"v1/50")
    for name in sorted(mesh):
        h.update(name.encode())
        h.update(np.ascontiguousarray(mesh[name]).tobytes())
    decoys.plant(cache_dir / f"{h.hexdigest()}.{os.getpid()}.tmp.npz")
    decoys.freeze()
    assert_own_file(libero_setup.write_config(config_dir))
    assert render_meshes._cached_decimation(mesh, 50) is not None
    decoys.assert_untouched()
    assert_own_file(cache_dir / f"{h.hexdigest()}.npz")


@pytest.mark.sim
def test_the_compiled_scene_cache_writes_nothing_through_links_at_its_temporaries(tmp_path):
    """Before: each entry's file went through ``.NAME.<pid>.<thread>.tmp``, a name anyone can predict."""
    import threading

    from geocond.sim.libero_setup import ensure_libero
    from geocond.sim.scene_cache import SceneCache, scene_key

    ensure_libero()  # MuJoCo's GL backend, as a job sets it
    scene = '<mujoco><worldbody><body><freejoint/><geom size="0.1" mass="1"/></body></worldbody></mujoco>'
    cache = SceneCache(tmp_path / "scenes", log=lambda s: None)
    decoys = Decoys(tmp_path)
    for path in cache.paths(scene_key(scene)):
        decoys.plant(path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp"))
        decoys.plant(path, "nothing")
    decoys.freeze()
    cache.compile(scene)
    decoys.assert_untouched()
    for path in cache.paths(scene_key(scene)):
        assert_own_file(path)
    assert cache.load(scene_key(scene)) is not None


# ---------------------------------------------------------------- --out given as a link
def test_a_dangling_out_link_is_named_with_its_target(tmp_path, capsys):
    """Before: "File exists"."""
    records = main_records(tmp_path / "r.jsonl")
    out = tmp_path / "analysis"
    out.symlink_to(tmp_path / "gone")
    assert cli_main(["analyze", str(records), "--out", str(out)]) == 2
    assert f"--out {out} is a link to {tmp_path / 'gone'}, which does not exist" in capsys.readouterr().err
    assert cli_main(["train", "--policy", "c0", "--seed", "0", "--manifest", "m.json", "--cache", "c.h5",
                     "--out", str(out)]) == 2
    assert f"--out {out} is a link to {tmp_path / 'gone'}, which does not exist" in capsys.readouterr().err
    assert cli_main(["checkpoint", "--arch", "tiny", "--out", str(out)]) == 2
    assert f"--out {out} is a link to {tmp_path / 'gone'}, which does not exist" in capsys.readouterr().err
    assert not (tmp_path / "gone").exists()


def other_file_system_folder(tmp_path: Path) -> Path:
    """A new folder on another file system than ``tmp_path`` (a tmpfs), or skip where there is none."""
    import tempfile

    for root in ("/dev/shm", "/run/user/%d" % os.getuid(), "/tmp"):
        if os.path.isdir(root) and os.access(root, os.W_OK) and os.stat(root).st_dev != os.stat(tmp_path).st_dev:
            return Path(tempfile.mkdtemp(prefix="geocond-test-", dir=root))
    pytest.skip("no writable folder on another file system than the test's temporary folder")


def test_out_as_a_link_to_another_file_system_works(tmp_path):
    """Before: "Invalid cross-device link" (the analysis was built beside the link, not in its target)."""
    import shutil

    records = main_records(tmp_path / "r.jsonl")
    elsewhere = other_file_system_folder(tmp_path)
    try:
        (elsewhere / "notes.txt").write_text("mine")
        out = tmp_path / "analysis"
        out.symlink_to(elsewhere)
        assert cli_main(["analyze", str(records), "--out", str(out), "--no-contrasts"]) == 0
        assert sorted(os.listdir(elsewhere)) == ["figures", "notes.txt", "summary.json", "tables"]
        assert out.is_symlink() and (elsewhere / "tables" / "main.tex").is_file()
    finally:
        shutil.rmtree(elsewhere)


# ---------------------------------------------------------------- videos (the simulator)
@pytest.mark.sim
def test_a_video_and_its_page_are_written_through_no_link(tmp_path):
    """Before: ffmpeg wrote ``NAME.tmp.mp4`` through a link there."""
    from fixtures.expert_runner import ExpertRunner
    from geocond.evaluate.rollout import EpisodeSpec, evaluate_cell
    from geocond.evaluate.videos import cell_videos, video_name
    from geocond.records import load_records
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    cell = tmp_path / "cells" / "main.jsonl"
    with LiberoTaskEnv(0, SimConfig(cameras=(), max_steps=4)) as env:
        evaluate_cell(env, ExpertRunner(0), [EpisodeSpec("main", 0, 0)], {"condition": "c0", "task": 0}, cell,
                      log=lambda s: None)
    (rec,) = load_records([cell])
    out = tmp_path / "videos"
    video = out / (video_name(rec) + ".mp4")
    decoys = Decoys(tmp_path)
    decoys.plant(video.with_name(video.stem + ".tmp.mp4"))
    decoys.plant(video)
    decoys.plant(video.with_suffix(".html"), "nothing")
    decoys.plant(out / "videos.json")
    decoys.freeze()
    cell_videos([cell], out, size=32)
    decoys.assert_untouched()
    for path in (video, video.with_suffix(".html"), out / "videos.json"):
        assert_own_file(path)
