"""HDF5 round trip and split manifest (synthetic files, no simulator)."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from fixtures.demos import fake_demo, write_fake
from geocond.cli import main as cli_main
from geocond.data.hdf5 import read_demos, read_info, write_demos
from geocond.data.manifest import initial_states, make_manifest, verify_manifest
from geocond.errors import InputError
from geocond.hashing import sha256_file


def test_hdf5_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    demos = write_fake(tmp_path / "t0.hdf5", 0, 3, rng)
    back = read_demos(tmp_path / "t0.hdf5")
    assert [d.demo_id for d in back] == [0, 1, 2]
    for a, b in zip(demos, back):
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.states, b.states)
        for k in a.obs:
            assert np.array_equal(a.obs[k], b.obs[k])
        for k in a.images:
            assert np.array_equal(a.images[k], b.images[k])  # upright in, upright out
        assert np.array_equal(a.poses, b.poses) and b.init_state_id == a.init_state_id
        assert b.rewards[-1] == 1 and b.dones[-1] == 1 and b.dones[:-1].sum() == 0
        assert b.task_id == 0 and b.instruction == "task 0" and b.model_file == "<mujoco/>"
    with h5py.File(tmp_path / "t0.hdf5", "r") as f:
        attrs = f["data"].attrs
        assert attrs["num_demos"] == 3 and attrs["total"] == 5 + 6 + 7
        assert json.loads(attrs["problem_info"])["language_instruction"] == "task 0"
        assert json.loads(attrs["env_args"])["problem_name"] == "libero_tabletop_manipulation"
        assert f["data/demo_1"].attrs["num_samples"] == 6
        # stored in LIBERO's raw orientation
        assert np.array_equal(f["data/demo_0/obs/agentview_rgb"][()], demos[0].images["agentview"][:, ::-1, ::-1])


def test_reads_official_layout_without_our_attrs(tmp_path):
    """An official-style file (no geocond attrs, no init_state_id) is read; task from bddl name."""
    p = tmp_path / "official_demo.hdf5"
    with h5py.File(p, "w") as f:
        g = f.create_group("data")
        g.attrs["problem_info"] = json.dumps({"language_instruction": "pick it"})
        g.attrs["bddl_file_name"] = ("libero/bddl_files/libero_spatial/pick_up_the_black_bowl_next_to_the_"
                                     "plate_and_place_it_on_the_plate.bddl")
        g.attrs["env_args"] = "{}"
        d = g.create_group("demo_3")
        d.create_dataset("actions", data=np.zeros((4, 7)))
        d.create_dataset("states", data=np.zeros((4, 92)))
        d.create_group("obs").create_dataset("agentview_rgb", data=np.zeros((4, 8, 8, 3), np.uint8))
        d.attrs["model_file"] = "<mujoco/>"
    pytest.importorskip("libero")
    info = read_info(p)
    assert info.task_id == 8 and info.init_state_ids == {3: None} and not info.ours
    (demo,) = read_demos(p)
    assert demo.demo_id == 3 and demo.init_state_id is None and demo.images["agentview"].shape == (4, 8, 8, 3)


def test_official_layout_writes_libero_fields_and_none_of_ours(tmp_path):
    """`geocond demos --layout official`'s writer: what LIBERO's files hold, read back as official."""
    rng = np.random.default_rng(2)
    demos = [fake_demo(rng, 4 + i, i) for i in range(2)]
    bddl = "/nonexistent/libero_spatial/pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate.bddl"
    for layout in ("geocond", "official"):
        write_demos(tmp_path / f"{layout}.hdf5", demos, task_id=8, instruction="pick it",
                    problem_name="libero_tabletop_manipulation", bddl_file_name=bddl, layout=layout)
    with h5py.File(tmp_path / "geocond.hdf5", "r") as ours, h5py.File(tmp_path / "official.hdf5", "r") as off:
        ours_only = {k for k in ours["data"].attrs if k.startswith("geocond_")}
        assert ours_only and set(off["data"].attrs) == set(ours["data"].attrs) - ours_only
        for name in ("demo_0", "demo_1"):
            assert set(off["data"][name].attrs) == set(ours["data"][name].attrs) - {"init_state_id", "seed"}
            assert set(off["data"][name]["obs"]) == set(ours["data"][name]["obs"]) - {"geocond_poses"}
            assert off["data"][name].attrs["model_file"] == "<mujoco/>"
    pytest.importorskip("libero")
    info = read_info(tmp_path / "official.hdf5")
    assert not info.ours and info.task_id == 8 and info.init_state_ids == {0: None, 1: None}
    back = read_demos(tmp_path / "official.hdf5")
    assert all(d.init_state_id is None and d.seed is None and d.poses is None for d in back)
    assert np.array_equal(back[1].images["wrist"], demos[1].images["wrist"])
    with pytest.raises(InputError, match="layout 'libero'"):
        write_demos(tmp_path / "x.hdf5", demos, task_id=8, instruction="", problem_name="", bddl_file_name=bddl,
                    layout="libero")


@pytest.fixture
def demo_dir(tmp_path):
    rng = np.random.default_rng(1)
    d = tmp_path / "demos"
    for t in (0, 4):
        write_fake(d / f"task{t}.hdf5", t, 6, rng)
    return d


def test_manifest_make_is_deterministic_and_disjoint(demo_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    files = ["demos/task0.hdf5", "demos/task4.hdf5"]
    m1 = make_manifest(files, 4, 10, seed=7, out="m.json")
    m2 = make_manifest(files, 4, 10, seed=7)
    assert m1["tasks"] == m2["tasks"]
    assert m1["tasks"] != make_manifest(files, 4, 10, seed=8)["tasks"]
    for t in ("0", "4"):
        e = m1["tasks"][t]
        assert len(e["train_demos"]) == 4 and len(e["heldout_init_states"]) == 10
        assert not set(e["heldout_init_states"]) & set(e["train_init_states"])
    assert m1["files"][0]["sha256"] == sha256_file("demos/task0.hdf5")
    assert {"hf-libero", "robosuite", "mujoco", "geocond"} <= set(m1["packages"])
    assert m1["files"][0]["produced_by"]["mujoco"]
    verify_manifest("m.json")
    with pytest.raises(InputError, match="asks for 7"):
        make_manifest(files, 7, 10, seed=0)


@pytest.mark.parametrize("layout", ["geocond", "official"])
def test_fit_and_frame_start_from_the_training_demos_of_official_and_scripted_files_alike(tmp_path, layout):
    """The experiments from training get the task's first training demos (their demo_N indices), for
    official files too, which record no init-state id: never benchmark states looked up by id."""
    pytest.importorskip("libero")
    from geocond.evaluate.episode import load_demo_starts

    rng = np.random.default_rng(3)
    demos = [fake_demo(rng, 3, init_id) for init_id in (11, 12, 13, 14, 15)]
    bddl = "/nonexistent/libero_spatial/pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate.bddl"
    path = tmp_path / f"{layout}.hdf5"
    write_demos(path, demos, task_id=8, instruction="pick it", problem_name="p", bddl_file_name=bddl, layout=layout)
    m = make_manifest([path], 3, 10, seed=0)
    train = m["tasks"]["8"]["train_demos"]
    assert initial_states(m, 8, "train", 2) == (train[:2], "train_demos")
    assert initial_states(m, 8, "heldout", 4) == (m["tasks"]["8"]["heldout_init_states"][:4], None)
    with pytest.raises(InputError, match="task 8 has 3 training demos"):
        initial_states(m, 8, "train", 4)
    starts = load_demo_starts(path, train[:2])
    for start, i in zip(starts, train[:2]):
        assert start.demo == i and np.array_equal(start.state, demos[i].states[0])
        assert start.init_state_id == (demos[i].init_state_id if layout == "geocond" else None)
        assert start.model_file == (None if layout == "geocond" else "<mujoco/>")
    assert starts[0].sha256 != starts[1].sha256


def test_manifest_verify_detects_tamper_missing_extra(demo_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    make_manifest(["demos/task0.hdf5", "demos/task4.hdf5"], 3, 5, seed=0, out="m.json")
    assert cli_main(["manifest", "verify", "m.json"]) == 0
    assert capsys.readouterr().out.strip().endswith("manifest ok")
    old = sha256_file("demos/task0.hdf5")
    # tamper: change one action value
    with h5py.File("demos/task0.hdf5", "r+") as f:
        f["data/demo_0/actions"][0, 0] += 0.5
    new = sha256_file("demos/task0.hdf5")
    with pytest.raises(InputError) as err:
        verify_manifest("m.json")
    assert "task0.hdf5" in str(err.value) and old in str(err.value) and new in str(err.value)
    assert cli_main(["manifest", "verify", "m.json"]) == 2
    assert old in capsys.readouterr().err
    # missing
    (demo_dir / "task0.hdf5").rename(tmp_path / "elsewhere.hdf5")
    with pytest.raises(InputError, match="missing"):
        verify_manifest("m.json")
    (tmp_path / "elsewhere.hdf5").rename(demo_dir / "task0.hdf5")
    with h5py.File("demos/task0.hdf5", "r+") as f:
        f["data/demo_0/actions"][0, 0] -= 0.5
    # HDF5 writes may not restore bytes exactly; rebuild the manifest for the extra-file check
    make_manifest(["demos/task0.hdf5", "demos/task4.hdf5"], 3, 5, seed=0, out="m.json")
    verify_manifest("m.json")
    (demo_dir / "task9.hdf5").write_bytes(b"x")
    with pytest.raises(InputError, match="extra file .*task9.hdf5"):
        verify_manifest("m.json")
    # --root makes relative paths relative to another folder
    (demo_dir / "task9.hdf5").unlink()
    monkeypatch.chdir(demo_dir)
    assert cli_main(["manifest", "verify", str(tmp_path / "m.json"), "--root", str(tmp_path)]) == 0


def test_demos_geocond_made_for_tasks_no_longer_studied_are_not_extra_files(demo_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    make_manifest(["demos/task0.hdf5"], 3, 5, seed=0, out="m.json")  # task4.hdf5 is left from a larger run
    verify_manifest("m.json")


def test_demo_lock_is_written_at_first_use_and_then_checked(demo_dir, tmp_path):
    from geocond.data.manifest import check_demo_lock

    files = sorted(demo_dir.glob("*.hdf5"))
    lock = tmp_path / "config" / "official-demos.lock.json"
    assert check_demo_lock(lock, files) == "created"
    assert json.loads(lock.read_text())["files"]["task0.hdf5"]["sha256"] == sha256_file(files[0])
    assert check_demo_lock(lock, files) == "verified"
    with h5py.File(files[0], "r+") as f:
        f["data/demo_0/actions"][0, 0] += 0.5
    with pytest.raises(InputError, match="task0.hdf5 changed .*--update"):
        check_demo_lock(lock, files)
    with pytest.raises(InputError, match="task4.hdf5 is missing"):
        check_demo_lock(lock, files[:1])
    (demo_dir / "task9.hdf5").write_bytes(b"x")
    with pytest.raises(InputError, match="task9.hdf5 is not pinned"):
        check_demo_lock(lock, files + [demo_dir / "task9.hdf5"])


def test_manifest_lock_update_accepts_a_deliberate_change(demo_dir, tmp_path, capsys):
    files = [str(p) for p in sorted(demo_dir.glob("*.hdf5"))]
    lock = str(tmp_path / "lock.json")
    assert cli_main(["manifest", "lock", "--demos", *files, "--lock", lock]) == 0
    assert cli_main(["manifest", "lock", "--demos", files[0], "--lock", lock]) == 2
    assert "--update" in capsys.readouterr().err
    assert cli_main(["manifest", "lock", "--demos", files[0], "--lock", lock, "--update"]) == 0
    assert cli_main(["manifest", "lock", "--demos", files[0], "--lock", lock]) == 0


@pytest.mark.parametrize("change", ["tamper", "delete", "extra"])
def test_changed_missing_or_extra_demo_stops_the_workflow_before_any_job(workdir, change):
    """Without the check, Snakemake would re-make the manifest from the altered file and go on."""
    import os
    import subprocess
    import sys

    rng = np.random.default_rng(2)
    demos = workdir / "results/data/demos"
    for t in (0, 8):
        write_fake(demos / f"task{t}.hdf5", t, 2, rng)
    subprocess.run([sys.executable, "-m", "geocond.cli", "manifest", "make", "--demos", "results/data/demos/task0.hdf5",
                    "results/data/demos/task8.hdf5", "--n-train", "1", "--n-heldout", "1", "--seed", "0",
                    "--out", "results/data/manifest.json"], cwd=workdir, check=True, capture_output=True)
    manifest = (workdir / "results/data/manifest.json").read_bytes()
    if change == "tamper":
        with h5py.File(demos / "task0.hdf5", "r+") as f:
            f["data/demo_0/actions"][0, 0] += 0.5
    elif change == "delete":
        (demos / "task0.hdf5").unlink()
    else:
        (demos / "task5.hdf5").write_bytes(b"not ours")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-j1", "results/data/manifest.verified",
                           "--configfile", "config/smoke.yaml"], cwd=workdir, capture_output=True, text=True, env=env)
    assert proc.returncode != 0
    named = {"tamper": "task0.hdf5 changed", "delete": "task0.hdf5 is missing", "extra": "task5.hdf5"}[change]
    assert named in proc.stderr and "delete results/data/manifest.json" in proc.stderr, proc.stderr[-3000:]
    assert (workdir / "results/data/manifest.json").read_bytes() == manifest
    assert not (workdir / "results/data/manifest.verified").exists()


def _edit(path, change):
    m = json.loads(Path(path).read_text())
    change(m)
    Path(path).write_text(json.dumps(m))


def test_heldout_states_that_overlap_the_training_states_are_refused_wherever_the_manifest_is_read(
        demo_dir, tmp_path, monkeypatch, capsys):
    """Before: such a manifest passed `manifest verify` and its training states were evaluated as held-out."""
    from geocond.data.manifest import load_manifest

    monkeypatch.chdir(tmp_path)
    make_manifest(["demos/task0.hdf5", "demos/task4.hdf5"], 3, 5, seed=0, out="m.json")
    train_init = json.loads(Path("m.json").read_text())["tasks"]["4"]["train_init_states"]
    _edit("m.json", lambda m: m["tasks"]["4"]["heldout_init_states"].__setitem__(0, train_init[1]))
    with pytest.raises(InputError) as err:
        load_manifest("m.json")  # the one reader: evaluate, cache, train and verify all use it
    message = str(err.value)
    assert message.startswith("m.json: task 4: held-out initial states") and f"[{train_init[1]}]" in message
    assert "disjoint" in message
    assert cli_main(["manifest", "verify", "m.json"]) == 2
    assert f"task 4: held-out initial states [{train_init[1]}]" in capsys.readouterr().err


def test_nulled_train_init_states_do_not_hide_an_overlap_from_manifest_verify(demo_dir, tmp_path, monkeypatch):
    """verify reads the training demos' init_state_id from the demo file itself."""
    from geocond.data.manifest import load_manifest

    monkeypatch.chdir(tmp_path)
    make_manifest(["demos/task0.hdf5"], 3, 5, seed=0, out="m.json")
    split = json.loads(Path("m.json").read_text())["tasks"]["0"]
    demo, state = split["train_demos"][0], split["train_init_states"][0]

    def hide(m):
        m["tasks"]["0"]["train_init_states"] = [None] * 3
        m["tasks"]["0"]["heldout_init_states"][0] = state

    _edit("m.json", hide)
    load_manifest("m.json")  # nothing recorded to compare with
    with pytest.raises(InputError, match=rf"task 0: held-out initial states \[{state}\] are the initial states of "
                                         rf"training demos in demos/task0.hdf5 \(demo_{demo} started from {state}\)"):
        verify_manifest("m.json")
    _edit("m.json", lambda m: m["tasks"]["0"]["heldout_init_states"].__setitem__(0, 49))  # no overlap, still wrong
    with pytest.raises(InputError, match=rf"task 0: train_init_states disagree .*\(demo_{demo}: None in the "
                                         rf"manifest, {state} in the file"):
        verify_manifest("m.json")


@pytest.mark.parametrize("where, field", [("files", "sha256"), ("files", "path"),
                                          ("tasks", "heldout_init_states"), ("tasks", "file")])
def test_a_manifest_entry_without_a_field_names_the_file_the_entry_and_the_field(
        demo_dir, tmp_path, monkeypatch, capsys, where, field):
    """Before: a KeyError traceback (e.g. entry['sha256'] in verify_manifest)."""
    monkeypatch.chdir(tmp_path)
    make_manifest(["demos/task0.hdf5", "demos/task4.hdf5"], 3, 5, seed=0, out="m.json")
    _edit("m.json", lambda m: (m["files"][1] if where == "files" else m["tasks"]["4"]).pop(field))
    assert cli_main(["manifest", "verify", "m.json"]) == 2
    message = capsys.readouterr().err
    entry = "files[1] (demos/task4.hdf5)" if field == "sha256" else "files[1]" if where == "files" else "tasks['4']"
    assert f"m.json: entry {entry}" in message and repr(field) in message and "Traceback" not in message
    assert "geocond manifest make" in message


def test_a_manifest_with_fields_of_the_wrong_type_is_refused(demo_dir, tmp_path, monkeypatch):
    from geocond.data.manifest import load_manifest

    monkeypatch.chdir(tmp_path)
    make_manifest(["demos/task0.hdf5"], 3, 5, seed=0, out="m.json")
    for change, match in [(lambda m: m["files"][0].__setitem__("sha256", 7), "field 'sha256' must be a string"),
                          (lambda m: m["files"][0].__setitem__("sha256", "abc"), "not a SHA-256"),
                          (lambda m: m.__setitem__("files", {}), "field 'files' must be a list"),
                          (lambda m: m["tasks"]["0"].__setitem__("heldout_init_states", [1, 1]), "more than once"),
                          (lambda m: m["tasks"]["0"].__setitem__("heldout_init_states", ["1"]), "list of initial"),
                          (lambda m: m["tasks"]["0"]["train_init_states"].pop(), "3 train_demos but 2")]:
        make_manifest(["demos/task0.hdf5"], 3, 5, seed=0, out="m.json")
        _edit("m.json", change)
        with pytest.raises(InputError, match=match):
            load_manifest("m.json")
    Path("m.json").write_text("[]")
    with pytest.raises(InputError, match="expected a JSON object"):
        load_manifest("m.json")
