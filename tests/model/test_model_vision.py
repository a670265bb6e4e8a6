"""Frozen vision features: patches as the Qwen processor makes them, pooled pre-merger states, CLI."""

import h5py
import numpy as np
import pytest
import torch

from geocond.cli import main
from geocond.model.backbone import load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.vision import VisionEncoder

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def encoder():
    return VisionEncoder(load_backbone(BackboneConfig("tiny")))


def test_patches_match_the_transformers_processor(encoder):
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    imgs = np.random.default_rng(0).integers(0, 256, (2, 64, 96, 3), dtype=np.uint8)
    patches, grid = encoder.preprocess(imgs)
    proc = Qwen2VLImageProcessorPil(patch_size=16, merge_size=2, temporal_patch_size=2,
                                    image_mean=[0.5] * 3, image_std=[0.5] * 3)
    ref = proc(images=list(imgs), do_resize=False, return_tensors="pt")
    assert torch.equal(grid, ref["image_grid_thw"])
    assert torch.allclose(patches, ref["pixel_values"].float(), atol=1e-6)


def test_encode_pools_pre_merger_states_per_image(encoder):
    imgs = np.random.default_rng(1).integers(0, 256, (3, 128, 128, 3), dtype=np.uint8)
    feats = encoder.encode(imgs)
    assert feats.shape == (3, 32) and feats.dtype == torch.float32
    assert torch.allclose(encoder.encode(imgs[1:2]), feats[1:2], atol=1e-5)  # images do not interact
    patches, grid = encoder.preprocess(imgs[:1])
    with torch.no_grad():
        states = encoder.visual(patches, grid_thw=grid).last_hidden_state
    assert states.shape == (64, 32)
    assert torch.allclose(states.mean(0), feats[0], atol=1e-5)
    assert encoder.encode(np.zeros((1, 100, 90, 3), np.uint8)).shape == (1, 32)  # resized to 96x96


def test_encode_rejects_non_uint8(encoder):
    from geocond.errors import InputError

    with pytest.raises(InputError, match="uint8"):
        encoder.encode(np.zeros((1, 32, 32, 3), np.float32))


def _cache(path, lengths):
    rng = np.random.default_rng(2)
    with h5py.File(path, "w") as f:
        for eid, T in lengths.items():
            for cam in ("agentview", "wrist"):
                f.create_dataset(f"episodes/{eid}/images/{cam}", data=rng.integers(0, 256, (T, 64, 64, 3), dtype=np.uint8))


def test_vision_features_command(tmp_path, capsys):
    _cache(tmp_path / "cache.h5", {"0": 3, "1": 5})
    rc = main(["vision-features", "--cache", str(tmp_path / "cache.h5"), "--settings", '{"backbone": {"source": "tiny"}}',
               "--out", str(tmp_path / "vision.h5"), "--batch", "2"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "episode 0 (1/2)" in err and "episode 1 (2/2)" in err
    enc = VisionEncoder(load_backbone(BackboneConfig("tiny")))
    with h5py.File(tmp_path / "vision.h5") as out, h5py.File(tmp_path / "cache.h5") as src:
        assert out.attrs["vision_dim"] == 32
        v = out["episodes/1/vision"][()]
        assert v.shape == (5, 64) and v.dtype == np.float32
        want = torch.cat([enc.encode(src["episodes/1/images/agentview"][()]),
                          enc.encode(src["episodes/1/images/wrist"][()])], -1).numpy()
        np.testing.assert_allclose(v, want, atol=1e-5)


def test_vision_features_names_a_missing_camera(tmp_path, capsys):
    with h5py.File(tmp_path / "cache.h5", "w") as f:
        f.create_dataset("episodes/7/images/agentview", data=np.zeros((2, 32, 32, 3), np.uint8))
    rc = main(["vision-features", "--cache", str(tmp_path / "cache.h5"), "--settings", '{"backbone": {"source": "tiny"}}',
               "--out", str(tmp_path / "vision.h5")])
    assert rc == 2
    assert "episodes/7/images/wrist" in capsys.readouterr().err
    assert not (tmp_path / "vision.h5").exists()


def test_vision_features_reads_top_level_demo_groups(tmp_path):
    rng = np.random.default_rng(3)
    with h5py.File(tmp_path / "cache.h5", "w") as f:
        for name, T in (("demo_10", 2), ("demo_2", 3)):
            for cam in ("agentview", "wrist"):
                f.create_dataset(f"{name}/images/{cam}", data=rng.integers(0, 256, (T, 32, 32, 3), dtype=np.uint8))
            f.create_dataset(f"{name}/actions", data=np.zeros((T, 7), np.float32))
    assert main(["vision-features", "--cache", str(tmp_path / "cache.h5"), "--settings", '{"backbone": {"source": "tiny"}}',
                 "--out", str(tmp_path / "vision.h5")]) == 0
    with h5py.File(tmp_path / "vision.h5") as out:
        assert list(out["episodes"]) == ["demo_10", "demo_2"]
        assert out["episodes/demo_2/vision"].shape == (3, 64)


def test_a_truncated_vision_file_is_an_input_error_naming_it_and_saying_to_rebuild_it(tmp_path, capsys):
    """Before: an OSError from h5py (a killed copy, a full disk)."""
    from geocond.errors import InputError
    from geocond.model.vision import load_vision_features

    _cache(tmp_path / "cache.h5", {"0": 3})
    vision = tmp_path / "vision.h5"
    assert main(["vision-features", "--cache", str(tmp_path / "cache.h5"), "--settings",
                 '{"backbone": {"source": "tiny"}}', "--out", str(vision)]) == 0
    assert load_vision_features(vision)["0"].shape == (3, 64)  # its digest holds
    vision.write_bytes(vision.read_bytes()[:1000])
    with pytest.raises(InputError, match="truncated or corrupt") as err:
        load_vision_features(vision)
    assert str(vision) in str(err.value) and "rule vision_features" in str(err.value)
    (tmp_path / "cache.h5").write_bytes(b"not hdf5")
    assert main(["vision-features", "--cache", str(tmp_path / "cache.h5"), "--settings",
                 '{"backbone": {"source": "tiny"}}', "--out", str(tmp_path / "v2.h5")]) == 2
    message = capsys.readouterr().err
    assert f"{tmp_path / 'cache.h5'}: not a readable HDF5 file, truncated or corrupt" in message
    assert "Traceback" not in message and not (tmp_path / "v2.h5").exists()
