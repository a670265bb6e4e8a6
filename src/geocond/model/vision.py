"""Frozen vision features: the checkpoint's own vision tower, pre-merger token states mean-pooled.

Patches are built here (no image processor, so no hidden min_pixels upscaling), following the
Qwen2-VL/Qwen3.5 processor exactly:

1. resize (bicubic, antialiased) to ``image_size`` x ``image_size`` if given, else round each side to the
   nearest multiple of ``patch_size * spatial_merge_size`` (32; 128x128 stays 128x128, no upscaling);
2. rescale to [0, 1] and normalise with the checkpoint's ``preprocessor_config.json`` image_mean /
   image_std (0.5 / 0.5, Qwen3-VL's values, when the file is absent);
3. flatten into patches in the processor's order (grid_h/m, grid_w/m, m, m, C, temporal, p, p), the
   single frame repeated over the temporal patch; grid_thw = (1, grid_h, grid_w).

The vision blocks' output (before the 2x2 merger, width = vision hidden size, 768 for 0.8B) is
mean-pooled over each image's patches: ``encode`` returns (N, D_v). :func:`write_vision_features`
stores them for every cached frame and :func:`load_vision_features` reads them back.

A vision-features file is bound to the cache it was computed from and to its own content:

* attrs ``cache_file`` (as given) and ``cache_sha256``, the SHA-256 of that cache file. Training
  (:func:`geocond.train.run.check_training_files`) compares it with the SHA-256 of the cache it is
  given, so features computed from another or an older cache are refused;
* attr ``features_sha256``: SHA-256 over the root attrs other than itself (JSON, sorted keys), then
  every ``episodes/<id>/vision`` in natural order of the ids (each: its name, dtype, shape, bytes).
  :func:`load_vision_features` hashes the arrays it reads and refuses a file whose digest differs
  (features changed in place: zeroed, say), and one without a digest (made before it was recorded);
* when the cache is geocond's (attr ``geocond_cache_version``), :func:`write_vision_features`
  hashes the images it reads as :mod:`geocond.data.cache` defines ``images_sha256``
  (:func:`cache_images_digest`) and refuses a cache whose images changed after it was written.

A truncated or corrupt file, a mismatch and a missing digest are InputErrors naming the file and
saying to rebuild it (in the workflow: delete it; Snakemake rebuilds it, rule ``vision_features``
or ``cache``).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from geocond.errors import GeocondError, InputError
from geocond.files import commit, temporary_beside
from geocond.hashing import sha256_file
from geocond.serialization import attr_value

DEFAULT_MEAN = (0.5, 0.5, 0.5)
DEFAULT_STD = (0.5, 0.5, 0.5)


class VisionEncoder:
    def __init__(self, backbone, image_size: int | None = None, device=None):
        self.visual = backbone.visual
        self.source = backbone.source
        vc = backbone.vision_config
        self.patch = int(vc.patch_size)
        self.temporal = int(vc.temporal_patch_size)
        self.merge = int(vc.spatial_merge_size)
        self.channels = int(vc.in_channels)
        self.dim = int(vc.hidden_size)
        self.factor = self.patch * self.merge
        if image_size is not None and (image_size < self.factor or image_size % self.factor):
            raise InputError(f"vision: image_size {image_size} must be a positive multiple of {self.factor}")
        self.image_size = image_size
        mean, std = DEFAULT_MEAN, DEFAULT_STD
        if backbone.folder is not None and (backbone.folder / "preprocessor_config.json").is_file():
            pp = json.loads((backbone.folder / "preprocessor_config.json").read_text())
            mean, std = tuple(pp.get("image_mean", mean)), tuple(pp.get("image_std", std))
        self.mean = torch.tensor(mean, dtype=torch.float32).view(1, -1, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).view(1, -1, 1, 1)
        self.device = device if device is not None else next(self.visual.parameters()).device
        self.dtype = next(self.visual.parameters()).dtype

    def target_size(self, h: int, w: int) -> tuple[int, int]:
        if self.image_size is not None:
            return self.image_size, self.image_size
        f = self.factor
        return max(f, int(round(h / f)) * f), max(f, int(round(w / f)) * f)

    def preprocess(self, images: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 (N, H, W, 3) -> (pixel patches (N*gh*gw, C*T*p*p), grid_thw (N, 3))."""
        if not isinstance(images, np.ndarray) or images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            got = f"{getattr(images, 'dtype', type(images))} {getattr(images, 'shape', '')}"
            raise InputError(f"vision: images must be uint8 (N, H, W, 3); got {got}")
        n, h, w, _ = images.shape
        x = torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 255.0
        th, tw = self.target_size(h, w)
        if (th, tw) != (h, w):
            x = torch.nn.functional.interpolate(x, size=(th, tw), mode="bicubic", antialias=True, align_corners=False)
        x = (x - self.mean) / self.std
        p, m, t, c = self.patch, self.merge, self.temporal, self.channels
        gh, gw = th // p, tw // p
        x = x.reshape(n, c, gh // m, m, p, gw // m, m, p)
        x = x.permute(0, 2, 5, 3, 6, 1, 4, 7)  # (n, gh/m, gw/m, m, m, C, p, p)
        x = x.unsqueeze(6).expand(n, gh // m, gw // m, m, m, c, t, p, p)
        patches = x.reshape(n * gh * gw, c * t * p * p)
        grid = torch.tensor([[1, gh, gw]] * n, dtype=torch.long)
        return patches, grid

    @torch.no_grad()
    def encode(self, images: np.ndarray) -> torch.Tensor:
        """uint8 (N, H, W, 3) -> mean-pooled pre-merger states (N, D_v), float32 on CPU."""
        n = images.shape[0] if hasattr(images, "shape") else 0
        if n == 0:
            return torch.zeros(0, self.dim)
        patches, grid = self.preprocess(images)
        out = self.visual(patches.to(self.device, self.dtype), grid_thw=grid.to(self.device))
        states = out.last_hidden_state  # (sum of patches, D_v), before the merger
        per_image = int(grid[0, 1] * grid[0, 2])
        return states.float().reshape(n, per_image, self.dim).mean(dim=1).cpu()

    def encode_batched(self, images: np.ndarray, batch: int = 64) -> torch.Tensor:
        return torch.cat([self.encode(images[i:i + batch]) for i in range(0, len(images), batch)] or [torch.zeros(0, self.dim)])


def encode_cameras(encoder: VisionEncoder, agentview: np.ndarray, wrist: np.ndarray, batch: int = 64) -> np.ndarray:
    """Per-step policy vision input (T, 2 * D_v) float32: agent-view then wrist (unscaled; the policy
    applies the 0.22 factor)."""
    if len(agentview) != len(wrist):
        raise InputError(f"vision: agentview has {len(agentview)} frames, wrist {len(wrist)}")
    a = encoder.encode_batched(agentview, batch)
    w = encoder.encode_batched(wrist, batch)
    return torch.cat([a, w], dim=-1).numpy().astype(np.float32)


def _natural(name: str):
    import re

    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", name)]


def _episode_groups(h5, path: Path) -> list[tuple[str, str]]:
    """(episode id, group path) of every episode: ``episodes/<id>`` (the agreed layout), or, when there
    is no ``episodes`` group, every top-level group holding ``images/`` (``demo_<N>`` caches)."""
    if "episodes" in h5:
        return [(eid, f"episodes/{eid}") for eid in sorted(h5["episodes"].keys(), key=_natural)]
    ids = [name for name in h5.keys() if hasattr(h5[name], "keys") and "images" in h5[name]]
    if not ids:
        raise InputError(
            f"{path}: no group 'episodes' and no top-level group with 'images' "
            "(expected episodes/<id>/images/{agentview,wrist} uint8 (T, H, W, 3))"
        )
    return [(eid, eid) for eid in sorted(ids, key=_natural)]


REBUILD_VISION = ("delete it and rebuild it (in the workflow, Snakemake rebuilds it: rule vision_features; or run "
                  "geocond vision-features --cache ... --out {path})")
REBUILD_CACHE = ("delete it and rebuild it (in the workflow, Snakemake rebuilds it and its vision features: rule "
                 "cache; or run geocond cache)")


def _hash_array(h, name: str, array: np.ndarray) -> None:
    array = np.ascontiguousarray(array)
    h.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
    h.update(array.tobytes())


def _features_digest(attrs, features) -> str:
    """``features_sha256`` (module docstring) of root ``attrs`` and ``features`` [(episode id, array)]."""
    h = hashlib.sha256()
    h.update(json.dumps({k: attr_value(attrs[k]) for k in attrs if k != "features_sha256"}, sort_keys=True).encode())
    for eid, arr in sorted(features, key=lambda kv: _natural(kv[0])):
        _hash_array(h, f"episodes/{eid}/vision", arr)
    return h.hexdigest()


def _group_images_sha256(name: str, images: dict) -> str:
    h = hashlib.sha256()
    for cam in sorted(images):
        _hash_array(h, f"{name}/images/{cam}", images[cam])
    return h.hexdigest()


def _combine(per_group: list[tuple[str, str]]) -> str:
    h = hashlib.sha256()
    for _, hexdigest in sorted(per_group, key=lambda kv: int(kv[0].split("_", 1)[1])):
        h.update(hexdigest.encode())
    return h.hexdigest()


def cache_images_digest(groups) -> str:
    """A geocond cache's ``images_sha256`` (:mod:`geocond.data.cache`) of ``groups``: [(``demo_<N>``,
    {camera: images})], in any order: per group, the SHA-256 of its cameras in name order (each
    ``demo_<N>/images/<camera>``, dtype, shape, bytes); then one SHA-256 of those in the order of N."""
    return _combine([(name, _group_images_sha256(name, images)) for name, images in groups])


def _read(src, key: str, cache: Path) -> np.ndarray:
    try:
        return src[key][()]
    except OSError as err:
        raise InputError(f"--cache {cache}: cannot read {key}, truncated or corrupt ({err}); {REBUILD_CACHE}") from None


def _open_cache(cache: Path):
    import h5py

    try:
        return h5py.File(cache, "r")
    except OSError as err:
        raise InputError(f"--cache {cache}: not a readable HDF5 file, truncated or corrupt ({err}); "
                         f"{REBUILD_CACHE}") from None


def write_vision_features(cache, encoder: VisionEncoder, out, batch: int = 64) -> Path:
    """Encode every frame of a cache's episodes into ``out``: ``episodes/<id>/vision`` (T, 2 * D_v)
    float32 (agent-view then wrist), with the cache's SHA-256 and the features' digest (module
    docstring); read back with :func:`load_vision_features`."""
    import h5py

    cache, out = Path(cache), Path(out)
    if not cache.is_file():
        raise InputError(f"--cache {cache}: no such file")
    cache_sha256 = sha256_file(cache)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = None
    try:
        tmp = temporary_beside(out)
        with _open_cache(cache) as src:
            ours = "geocond_cache_version" in src.attrs  # a geocond cache: its images carry a digest
            if ours and "images_sha256" not in src.attrs:
                raise InputError(f"--cache {cache}: attr 'images_sha256' missing (a cache made without its "
                                 f"digests); {REBUILD_CACHE}")
            try:
                groups = _episode_groups(src, cache)
                with h5py.File(tmp, "w") as dst:
                    dst.attrs["backbone"] = encoder.source
                    dst.attrs["vision_dim"] = encoder.dim
                    dst.attrs["cameras"] = json.dumps(["agentview", "wrist"])
                    dst.attrs["image_size"] = -1 if encoder.image_size is None else encoder.image_size
                    dst.attrs["pooling"] = "mean of pre-merger vision-block states per image"
                    dst.attrs["cache_file"] = str(cache)
                    dst.attrs["cache_sha256"] = cache_sha256
                    grp = dst.create_group("episodes")
                    written, images_read = [], []
                    for k, (eid, gpath) in enumerate(groups):
                        t0 = time.time()
                        frames = {}
                        for cam in ("agentview", "wrist"):
                            key = f"{gpath}/images/{cam}"
                            if key not in src:
                                raise InputError(f"{cache}: dataset {key} missing (expected uint8 (T, H, W, 3))")
                            arr = _read(src, key, cache)
                            if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
                                raise InputError(f"{cache}: dataset {key} is {arr.dtype} {arr.shape}; expected uint8 (T, H, W, 3)")
                            frames[cam] = arr
                        if ours:  # every camera of the group, as the cache's digest covers them
                            images = {cam: frames[cam] if cam in frames else _read(src, f"{gpath}/images/{cam}", cache)
                                      for cam in src[f"{gpath}/images"]}
                            images_read.append((gpath, _group_images_sha256(gpath, images)))
                        feats = encode_cameras(encoder, frames["agentview"], frames["wrist"], batch=batch)
                        g = grp.create_group(eid)
                        g.create_dataset("vision", data=feats)
                        written.append((eid, g["vision"][()]))
                        print(
                            f"vision-features: episode {eid} ({k + 1}/{len(groups)}): {len(feats)} steps, "
                            f"{time.time() - t0:.1f} s",
                            file=sys.stderr,
                            flush=True,
                        )
                    dst.attrs["features_sha256"] = _features_digest(dst.attrs, written)
            except OSError as err:
                raise GeocondError(f"vision-features: {err}") from None
            if ours:
                recorded, actual = attr_value(src.attrs["images_sha256"]), _combine(images_read)
                if actual != recorded:
                    raise InputError(f"--cache {cache}: its images do not match the digest recorded when it was "
                                     f"written (images_sha256 {recorded}, images {actual}): the file was "
                                     f"changed afterwards; {REBUILD_CACHE}")
        commit(tmp, out)
    except OSError as err:
        raise GeocondError(f"vision-features: {err}") from None
    finally:
        if tmp is not None:
            tmp.unlink(missing_ok=True)  # left only by a failure
    return out


def _open_vision(path: Path):
    import h5py

    if not path.is_file():
        raise InputError(f"{path}: no such vision-features file")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise InputError(f"{path}: not a readable HDF5 file, truncated or corrupt ({err}); "
                         f"{REBUILD_VISION.format(path=path)}") from None


def vision_source(path) -> dict:
    """The cache a vision-features file was computed from: ``cache_file`` (as given) and ``cache_sha256``."""
    path = Path(path)
    try:
        with _open_vision(path) as h5:
            for key in ("cache_file", "cache_sha256"):
                if key not in h5.attrs:
                    raise InputError(f"{path}: attr {key!r} missing (a vision-features file made before they were "
                                     f"bound to their cache); {REBUILD_VISION.format(path=path)}")
            return {key: str(attr_value(h5.attrs[key])) for key in ("cache_file", "cache_sha256")}
    except OSError as err:
        raise InputError(f"{path}: cannot read the file, truncated or corrupt ({err}); "
                         f"{REBUILD_VISION.format(path=path)}") from None


def load_vision_features(path) -> dict[str, np.ndarray]:
    """``episodes/<demo group>/vision`` (T, cameras * D_v) of a :func:`write_vision_features` file, after
    checking its ``features_sha256``."""
    path = Path(path)
    rebuild = REBUILD_VISION.format(path=path)
    try:
        with _open_vision(path) as h5:
            if "episodes" not in h5:
                raise InputError(f"{path}: no group 'episodes' (expected episodes/<demo>/vision); {rebuild}")
            if "features_sha256" not in h5.attrs:
                raise InputError(f"{path}: attr 'features_sha256' missing (a vision-features file made before its "
                                 f"digest was recorded); {rebuild}")
            out = {}
            for name, grp in h5["episodes"].items():
                if "vision" not in grp:
                    raise InputError(f"{path}: dataset episodes/{name}/vision missing; {rebuild}")
                out[name] = grp["vision"][()]
            recorded, actual = attr_value(h5.attrs["features_sha256"]), _features_digest(h5.attrs, out.items())
    except OSError as err:
        raise InputError(f"{path}: cannot read the file, truncated or corrupt ({err}); {rebuild}") from None
    if actual != recorded:
        raise InputError(f"{path}: its features do not match the digest recorded when they were computed "
                         f"(features_sha256 {recorded}, features {actual}): the file was changed afterwards; "
                         f"{rebuild}")
    return out
