"""The derived files (frame caches, vision features) are bound to their sources and to their own
content: an edit after they were made stops the next user of them, naming the file (no simulator)."""

import json

import h5py
import pytest
import torch

from fixtures.demos import TINY, cache_for, demos_manifest_and_cache
from geocond.cli import main
from geocond.data.cache import CACHE_VERSION, cache_rendering, check_cache_source, load_cache
from geocond.errors import InputError
from geocond.model.vision import load_vision_features, vision_source

torch.set_num_threads(1)
TRAIN = {"steps": 2, "batch_size": 2, "lr": 1e-3, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 2}






def vision_for(cache, out):
    assert main(["vision-features", "--cache", str(cache), "--settings", TINY, "--out", str(out)]) == 0
    return out




@pytest.fixture
def files(tmp_path, monkeypatch):
    """Demos -> manifest -> cache -> vision features, as the workflow lays them out (relative paths)."""
    monkeypatch.chdir(tmp_path)
    manifest, cache = demos_manifest_and_cache(tmp_path)
    vision = vision_for(cache, tmp_path / "vision" / "task0.h5")
    return manifest, cache, vision


def train(manifest, cache, vision, out, policy="c0"):
    settings = json.dumps({"backbone": {"source": "tiny"}, "train": TRAIN, "policy": {"chunk": 2}})
    args = ["train", "--policy", policy, "--seed", "0", "--manifest", str(manifest), "--cache", str(cache)]
    args += ["--vision", str(vision)] if vision is not None else []
    return main(args + ["--settings", settings, "--device", "cpu", "--out", str(out)])


def test_intact_derived_files_pass_their_checks_and_train(files, tmp_path):
    manifest, cache, vision = files
    check_cache_source(cache, manifest)
    assert len(load_cache(cache, images=True)) == 2
    assert vision_source(vision)["cache_file"] == str(cache)
    train_demos = json.loads(manifest.read_text())["tasks"]["0"]["train_demos"]
    assert set(load_vision_features(vision)) == {f"demo_{d}" for d in train_demos}
    assert train(manifest, cache, vision, tmp_path / "c0") == 0
    assert (tmp_path / "c0" / "policy" / "config.json").is_file()


def test_zeroed_vision_features_stop_training_naming_the_file(files, tmp_path, capsys):
    """Before: the next run retrained on the zeroed features without a word."""
    manifest, cache, vision = files
    with h5py.File(vision, "r+") as f:
        name = sorted(f["episodes"])[0]
        f[f"episodes/{name}/vision"][...] = 0.0
    with pytest.raises(InputError, match="features do not match the digest") as err:
        load_vision_features(vision)
    assert str(vision) in str(err.value) and "rule vision_features" in str(err.value)
    assert train(manifest, cache, vision, tmp_path / "c0") == 2
    message = capsys.readouterr().err
    assert str(vision) in message and "delete it" in message
    assert not (tmp_path / "c0" / "policy").exists()


def test_vision_features_of_another_cache_stop_training(files, tmp_path, capsys):
    """A cache remade with other content after its features were computed: the features are stale."""
    manifest, cache, vision = files
    cache_for(manifest, cache, seed_shift=10)  # a valid cache, with other frames
    check_cache_source(cache, manifest)
    load_cache(cache)  # its own digests hold
    assert train(manifest, cache, vision, tmp_path / "c0") == 2
    message = capsys.readouterr().err
    assert f"{vision}: computed from a cache with sha256" in message and str(cache) in message
    assert "rule vision_features" in message


def test_a_cache_edited_in_place_stops_a_state_policy_training(files, tmp_path, capsys):
    """The state-only policies read no vision file: the cache's own digest binds its arrays."""
    manifest, cache, _ = files
    with h5py.File(cache, "r+") as f:
        f[f"{sorted(f)[0]}/actions"][0, :] = 0.0
    with pytest.raises(InputError, match="arrays and attrs do not match the digest") as err:
        load_cache(cache, images=False)
    assert str(cache) in str(err.value) and "rule cache" in str(err.value)
    assert train(manifest, cache, None, tmp_path / "state", policy="state-rel") == 2
    assert f"{cache}: its arrays and attrs do not match" in capsys.readouterr().err


def test_cache_images_edited_before_their_vision_features_are_refused(files, tmp_path, capsys):
    manifest, cache, _ = files
    with h5py.File(cache, "r+") as f:
        f[f"{sorted(f)[-1]}/images/wrist"][0] = 0
    load_cache(cache, images=False)  # the arrays training reads are intact
    with pytest.raises(InputError, match="images do not match the digest"):
        load_cache(cache, images=True)
    out = tmp_path / "vision2.h5"
    assert main(["vision-features", "--cache", str(cache), "--settings", TINY, "--out", str(out)]) == 2
    message = capsys.readouterr().err
    assert str(cache) in message and "images do not match the digest" in message and "rule cache" in message
    assert not out.exists() and not list(tmp_path.glob(".vision2.h5.*"))


def test_a_cache_not_made_from_the_manifests_demos_is_refused(files, tmp_path, capsys):
    manifest, _, vision = files
    other = cache_for(manifest, tmp_path / "other.h5", demos_sha256="0" * 64)
    with pytest.raises(InputError, match="not made from the manifest's demos") as err:
        check_cache_source(other, manifest)
    assert str(other) in str(err.value) and "0" * 64 in str(err.value)
    train_demos = json.loads(manifest.read_text())["tasks"]["0"]["train_demos"]
    wrong = cache_for(manifest, tmp_path / "wrong.h5", demo_ids=[d for d in range(4) if d not in train_demos])
    with pytest.raises(InputError, match=rf"holds demos .* trains task 0 on demos \[{train_demos[0]}, "):
        check_cache_source(wrong, manifest)
    assert train(manifest, wrong, vision_for(wrong, tmp_path / "wrong_vision.h5"), tmp_path / "c0") == 2
    assert f"{wrong}: holds demos" in capsys.readouterr().err


def test_derived_files_made_without_digests_are_refused_with_what_to_do(files, tmp_path):
    manifest, cache, vision = files
    with h5py.File(cache, "r+") as f:
        f.attrs["geocond_cache_version"] = 2
    with pytest.raises(InputError, match=f"geocond_cache_version is 2, expected {CACHE_VERSION}.*delete it"):
        load_cache(cache)
    with h5py.File(vision, "r+") as f:
        del f.attrs["features_sha256"]
    with pytest.raises(InputError, match="attr 'features_sha256' missing.*rule vision_features"):
        load_vision_features(vision)


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_a_truncated_or_corrupt_cache_or_vision_file_is_an_input_error_naming_it(files, tmp_path, capsys, damage):
    """Before: an OSError from h5py."""
    manifest, cache, vision = files
    for path in (cache, vision):
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"\0garbage" * 64)
    with pytest.raises(InputError, match="truncated or corrupt") as err:
        load_vision_features(vision)
    assert str(vision) in str(err.value) and "rebuild it" in str(err.value)
    for read in (load_cache, cache_rendering, lambda path: check_cache_source(path, manifest)):
        with pytest.raises(InputError, match="truncated or corrupt") as err:
            read(cache)
        assert str(cache) in str(err.value) and "rebuild it" in str(err.value)
    assert train(manifest, cache, vision, tmp_path / "c0") == 2
    assert f"{cache}: not a readable HDF5 file, truncated or corrupt" in capsys.readouterr().err
    assert main(["vision-features", "--cache", str(cache), "--settings", TINY, "--out", str(tmp_path / "v.h5")]) == 2
    assert "truncated or corrupt" in capsys.readouterr().err


def test_a_missing_cache_is_named_before_anything_is_hashed(files, tmp_path, capsys):
    manifest, _, vision = files
    assert train(manifest, tmp_path / "missing.h5", vision, tmp_path / "c0") == 2
    assert f"{tmp_path / 'missing.h5'}: cache file not found" in capsys.readouterr().err
