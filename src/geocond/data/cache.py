"""Per-frame pose/image cache: replay training demos once so training renders nothing.

``build_cache(demos_file, manifest, task, out, sim)`` replays each training demo of ``task`` listed
in the manifest (``demos_file`` None: the manifest's file for ``task``): for every frame it sets the
stored simulator state (``states[t]``), reads EE/object/goal poses, renders both cameras once with
the rollouts' own :class:`geocond.sim.env.SimConfig` (size, multisampling, reflections, shadows:
recorded as ``rendering``, and checked against the evaluation's before a rollout). The feature
families of :mod:`geocond.features` are not stored: they depend on the policy's interval
(``open_loop_steps``), so the trainer computes them from the cached poses, actions and valid mask
(:func:`geocond.inputs.training_episodes`). The simulator scene is rebuilt like the
recording: for our demos with ``init_state_id``/``seed`` attrs by ``env.reset(init_state_id,
seed)`` (LIBERO's fixture placement is seeded); for official demos from their ``model_file``
XML.

Cache layout (HDF5)::

    /                      attrs: geocond_cache_version, task_id, instruction, camera_size,
                                  rendering (JSON of SimConfig.rendering()),
                                  demos_file, demos_sha256, max_steps (the clock's H),
                                  arrays_sha256, images_sha256 (the digests below)
    /demo_<N>/             attrs: demo_id, init_state_id (-1 if unknown), task_id, instruction,
                                  num_samples
      actions   (T, 7)  float64      stored demo actions (world frame), as executed: an EE-frame
                                     policy's previous actions rotate them exactly as its rollouts do
      proprio   (T, 8)  float32      EE pos, EE axis-angle, gripper qpos
      poses     (T, 21) float64      geocond.geometry.POSE (ee, obj, goal; pos + quat xyzw)
      valid     (T,)    bool         geocond.geometry.POSE.valid of the poses
      images/agentview, images/wrist  (T, S, S, 3) uint8, upright

A cache is bound to its source and to its own content (what a SHA-256 of the file cannot do from
inside it). ``demos_sha256`` is the SHA-256 of the demo file it was replayed from;
:func:`check_cache_source` (run by training before it reads a cache) refuses a cache whose
``demos_sha256`` is not the manifest's for the task's file, or whose demos are not the manifest's
``train_demos``. Two digests of the content are recorded when it is written and checked whenever
it is read (they hash arrays that are read anyway):

* ``arrays_sha256``: SHA-256 over the root attrs other than the two digests (JSON, sorted keys),
  then, per ``demo_<N>`` group in the order of N, the hex SHA-256 of its name, its attrs (JSON,
  sorted keys) and its ``actions``, ``proprio``, ``poses``, ``valid`` (each: name, dtype, shape,
  bytes); checked by :func:`load_cache`;
* ``images_sha256``: SHA-256 over, per ``demo_<N>`` group in the order of N, the hex SHA-256 of
  its ``images/<camera>`` in camera-name order (each: ``demo_<N>/images/<camera>``, dtype,
  shape, bytes); checked by :func:`load_cache` with ``images=True`` and by
  :func:`geocond.model.vision.write_vision_features`, which reads the images anyway (and computes
  the same digest: :func:`geocond.model.vision.cache_images_digest`).

A mismatch, a missing digest (a cache made before ``CACHE_VERSION`` 3) and a truncated or corrupt
file are InputErrors naming the file and saying to rebuild it (in the workflow: delete it,
Snakemake rebuilds it with rule ``cache``).
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geocond.data.hdf5 import read_demos
from geocond.data.manifest import load_manifest, training_split
from geocond.errors import InputError
from geocond.features import CLOCK_HORIZON_STEPS
from geocond.files import commit, temporary_beside
from geocond.geometry import POSE
from geocond.hashing import sha256_file
from geocond.serialization import attr_value
from geocond.sim.configuration import SimConfig
from geocond.sim.env import LiberoTaskEnv

CACHE_VERSION = 3
"""3: ``arrays_sha256`` and ``images_sha256`` bind the cache to its own content (module docstring);
a version-2 cache is rebuilt. 2: no per-frame feature-family datasets (g, rel14, clock) any more. They were the families at a
token every control step; a policy reads a token every ``open_loop_steps`` steps and its features
describe the interval between its frames, so the trainer computes them at the policy's interval
from ``poses``, ``actions`` and ``valid`` (:func:`geocond.inputs.training_episodes`). A version-1
cache holds everything a version-2 one does, but is rebuilt so that no stale per-step features
are read by mistake."""


@dataclass
class EpisodeFeatures:
    """One cached demonstration: what the module docstring's layout holds (the feature families are
    computed from it at a policy's interval: :func:`geocond.inputs.training_episodes`)."""

    task_id: int
    demo_id: int
    instruction: str
    actions: np.ndarray
    proprio: np.ndarray
    poses: np.ndarray
    valid: np.ndarray
    images: dict[str, np.ndarray] = field(default_factory=dict)
    init_state_id: int | None = None

    def __len__(self) -> int:
        return int(len(self.actions))

    @classmethod
    def from_observations(cls, observations, actions, instruction: str, task_id: int = 0,
                          demo_id: int = 0) -> "EpisodeFeatures":
        """What the cache stores for a rollout's observations (frame t before ``actions[t]``), e.g.
        an expert rollout: the same poses, proprio and valid mask, images as rendered."""
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 7)
        poses = np.stack([o.poses() for o in observations])
        valid = POSE.valid(poses)
        images = {k: np.stack([o.images[k] for o in observations]) for k in observations[0].images}
        return cls(task_id=int(task_id), demo_id=int(demo_id), instruction=instruction,
                   actions=actions, proprio=np.stack([o.proprio for o in observations]),
                   poses=poses, valid=valid,
                   images=images)


def replay_demo(env, demo, render: bool = True):
    """Replay one demo's stored states; returns the observation of every frame."""
    if demo.init_state_id is not None and demo.seed is not None:
        env.reset(demo.init_state_id, demo.seed, settle=False)
    elif demo.model_file:
        env.load_model_xml(demo.model_file)
    else:
        raise InputError(
            f"{demo.source}: demo_{demo.demo_id} has neither init_state_id/seed nor model_file; cannot rebuild its scene"
        )
    return [env.set_state(state, render=render) for state in demo.states]


ARRAYS = ("actions", "proprio", "poses", "valid")
DIGESTS = ("arrays_sha256", "images_sha256")
REBUILD = ("delete it and rebuild it (in the workflow, Snakemake rebuilds it: rule cache; or run geocond cache "
           "--manifest ... --task ... --out {path})")


def _hash_attrs(h, name: str, attrs) -> None:
    h.update(name.encode() + b"\0")
    h.update(json.dumps({k: attr_value(attrs[k]) for k in attrs if k not in DIGESTS}, sort_keys=True).encode() + b"\0")


def _hash_array(h, name: str, array: np.ndarray) -> None:
    array = np.ascontiguousarray(array)
    h.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
    h.update(array.tobytes())


def _number(path, name: str) -> int:
    try:
        return int(name.split("_", 1)[1])
    except (IndexError, ValueError):
        raise InputError(f"{path}: group {name!r}: expected a name 'demo_<N>'") from None


def _demo_names(f) -> list[str]:
    return sorted((k for k in f if k.startswith("demo_")), key=lambda n: _number(f.filename, n))


class _Digests:
    """``arrays_sha256`` and ``images_sha256`` (module docstring), fed one group at a time in any order."""

    def __init__(self, root_attrs):
        self.root = hashlib.sha256()
        _hash_attrs(self.root, "/", root_attrs)
        self.arrays: dict[int, str] = {}
        self.images: dict[int, str] = {}

    def group(self, name: str, attrs, arrays: dict, images: dict | None) -> None:
        n = int(name.split("_", 1)[1])
        h = hashlib.sha256()
        _hash_attrs(h, name, attrs)
        for key in ARRAYS:
            _hash_array(h, key, arrays[key])
        self.arrays[n] = h.hexdigest()
        if images is not None:
            h = hashlib.sha256()
            for cam in sorted(images):
                _hash_array(h, f"{name}/images/{cam}", images[cam])
            self.images[n] = h.hexdigest()

    def arrays_sha256(self) -> str:
        h = self.root.copy()
        for n in sorted(self.arrays):
            h.update(self.arrays[n].encode())
        return h.hexdigest()

    def images_sha256(self) -> str:
        h = hashlib.sha256()
        for n in sorted(self.images):
            h.update(self.images[n].encode())
        return h.hexdigest()


def write_cache(out, episodes, *, task: int, instruction: str, demos_file, demos_sha256: str,
                rendering: dict | None = None, camera_size: int | None = None,
                max_steps: int = CLOCK_HORIZON_STEPS) -> Path:
    """Write ``episodes`` (EpisodeFeatures, an iterable: each is written as it comes) as a cache with
    its digests (module docstring); the file appears only once complete."""
    import h5py

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_beside(out)
    root = {"geocond_cache_version": CACHE_VERSION, "task_id": int(task), "instruction": instruction,
            "demos_file": str(demos_file), "demos_sha256": demos_sha256, "max_steps": int(max_steps)}
    if rendering is not None:
        root["rendering"] = json.dumps(rendering, sort_keys=True)
    if camera_size is not None:
        root["camera_size"] = int(camera_size)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs.update(root)
            digests = _Digests(f.attrs)
            for ep in episodes:
                name = f"demo_{int(ep.demo_id)}"
                if name in f:
                    raise InputError(f"cache {out}: demo {ep.demo_id} given twice")
                g = f.create_group(name)
                g.attrs.update(
                    demo_id=int(ep.demo_id), init_state_id=-1 if ep.init_state_id is None else int(ep.init_state_id),
                    task_id=int(task), instruction=instruction, num_samples=len(ep.actions),
                )
                for key in ARRAYS:
                    g.create_dataset(key, data=getattr(ep, key))
                ig = g.create_group("images")
                for cam, arr in ep.images.items():
                    ig.create_dataset(cam, data=arr, compression="gzip", compression_opts=1)
                # hashed as stored, i.e. as load_cache reads them back
                digests.group(name, g.attrs, {key: g[key][()] for key in ARRAYS},
                              {cam: np.asarray(ep.images[cam], dtype=ig[cam].dtype) for cam in ig})
            f.attrs.update(arrays_sha256=digests.arrays_sha256(), images_sha256=digests.images_sha256())
        commit(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)  # left only by a failure
    return out


def build_cache(demos_file, manifest_path, task: int, out, sim=None, log=None) -> Path:
    """Write the cache of ``task``'s training demos, rendered with ``sim`` (a SimConfig; default
    SimConfig())."""
    import dataclasses

    m = load_manifest(manifest_path)
    split = training_split(m, task)
    demos_file = split["file"] if demos_file is None else demos_file  # default: the manifest's file
    sha = sha256_file(demos_file)
    listed = {Path(e["path"]).name: e["sha256"] for e in m["files"]}
    if Path(demos_file).name in listed and listed[Path(demos_file).name] != sha:
        raise InputError(
            f"{demos_file}: sha256 {sha} differs from manifest {manifest_path} ({listed[Path(demos_file).name]})"
        )
    demos = read_demos(demos_file, images=False, demo_ids=split.get("train_demos", []))
    if demos and demos[0].task_id != int(task):
        raise InputError(f"{demos_file}: holds task {demos[0].task_id}, --task is {task}")
    sim = dataclasses.replace(sim or SimConfig(), max_steps=CLOCK_HORIZON_STEPS)
    env = LiberoTaskEnv(int(task), sim)

    def replayed():
        for k, demo in enumerate(demos):
            ep = EpisodeFeatures.from_observations(replay_demo(env, demo), demo.actions, env.instruction,
                                                   int(task), int(demo.demo_id))
            ep.init_state_id = demo.init_state_id
            yield ep
            print(f"cache: task {task} demo_{demo.demo_id} ({k + 1}/{len(demos)}): "
                  f"{len(demo.actions)} frames", file=log or sys.stderr, flush=True)

    try:
        return write_cache(out, replayed(), task=int(task), instruction=env.instruction, demos_file=demos_file,
                           demos_sha256=sha, rendering=sim.rendering(), camera_size=int(sim.camera_size))
    finally:
        env.close()


def _open(path):
    """The cache ``path`` opened for reading; InputError when it is missing, truncated or corrupt."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: cache file not found")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise InputError(f"{path}: not a readable HDF5 file, truncated or corrupt ({err}); "
                         f"{REBUILD.format(path=path)}") from None


def _unreadable(path, err) -> InputError:
    return InputError(f"{path}: cannot read the cache, truncated or corrupt ({err}); {REBUILD.format(path=path)}")


def _check_version(path, f) -> None:
    version = attr_value(f.attrs.get("geocond_cache_version"))
    if version != CACHE_VERSION:
        raise InputError(f"{path}: attr geocond_cache_version is {version}, expected {CACHE_VERSION} (see "
                         f"CACHE_VERSION); {REBUILD.format(path=path)}")
    for key in DIGESTS:
        if key not in f.attrs:
            raise InputError(f"{path}: attr {key!r} missing (a cache made without its digests); "
                             f"{REBUILD.format(path=path)}")


def _check_digest(path, f, key: str, actual: str) -> None:
    recorded = attr_value(f.attrs[key])
    if actual != recorded:
        what = "arrays and attrs" if key == "arrays_sha256" else "images"
        raise InputError(f"{path}: its {what} do not match the digest recorded when it was written ({key} "
                         f"{recorded}, content {actual}): the file was changed afterwards; "
                         f"{REBUILD.format(path=path)}")


def cache_rendering(path) -> dict:
    """The render settings a cache's images were made with (:meth:`SimConfig.rendering`)."""
    path = Path(path)
    try:
        with _open(path) as f:
            text = f.attrs.get("rendering")
    except OSError as err:
        raise _unreadable(path, err) from None
    if text is None:
        raise InputError(f"{path}: attr 'rendering' missing (a cache made before render settings were "
                         f"recorded); {REBUILD.format(path=path)}")
    return json.loads(attr_value(text))


def cache_source(path) -> dict:
    """What a cache was made from: ``task_id``, ``demos_file``, ``demos_sha256`` and its ``demo_ids``."""
    path = Path(path)
    try:
        with _open(path) as f:
            _check_version(path, f)
            for key in ("task_id", "demos_file", "demos_sha256"):
                if key not in f.attrs:
                    raise InputError(f"{path}: attr {key!r} missing; {REBUILD.format(path=path)}")
            return {"task_id": int(attr_value(f.attrs["task_id"])), "demos_file": str(attr_value(f.attrs["demos_file"])),
                    "demos_sha256": str(attr_value(f.attrs["demos_sha256"])),
                    "demo_ids": [int(n.split("_", 1)[1]) for n in _demo_names(f)]}
    except OSError as err:
        raise _unreadable(path, err) from None


def check_cache_source(path, manifest_path) -> None:
    """InputError unless the cache ``path`` was replayed from the demo file the manifest pins for its
    task (``demos_sha256`` = the manifest's ``sha256`` of the task's ``file``) and holds exactly that
    task's ``train_demos``."""
    source = cache_source(path)
    manifest = load_manifest(manifest_path)
    task = source["task_id"]
    split = training_split(manifest, task)
    file = split.get("file")
    pinned = [e["sha256"] for e in manifest["files"]
              if e["path"] == file or (file is not None and Path(e["path"]).resolve() == Path(file).resolve())]
    if not pinned:
        raise InputError(f"{manifest_path}: pins no sha256 for task {task}'s demo file {file} (the source of "
                         f"cache {path}); remake the manifest with geocond manifest make")
    if source["demos_sha256"] != pinned[0]:
        raise InputError(f"{path}: replayed from {source['demos_file']} with sha256 {source['demos_sha256']}, but "
                         f"manifest {manifest_path} pins task {task}'s demos {file} at sha256 {pinned[0]}: the cache "
                         f"is not made from the manifest's demos; {REBUILD.format(path=path)}")
    wanted = sorted(int(d) for d in split.get("train_demos", []))
    if source["demo_ids"] != wanted:
        raise InputError(f"{path}: holds demos {source['demo_ids']}, but manifest {manifest_path} trains task {task} "
                         f"on demos {wanted}; {REBUILD.format(path=path)}")


def load_cache(path, *, images: bool = True) -> list[EpisodeFeatures]:
    """The cached demonstrations, after checking the file's digests (``images_sha256`` only with
    ``images``)."""
    path = Path(path)
    out = []
    try:
        with _open(path) as f:
            _check_version(path, f)
            digests = _Digests(f.attrs)
            for n in _demo_names(f):
                g = f[n]
                for key in ("demo_id", "init_state_id", "task_id", "instruction"):
                    if key not in g.attrs:
                        raise InputError(f"{path}: group {n} lacks attr {key!r}; {REBUILD.format(path=path)}")
                data = {}
                for key in ARRAYS:
                    if key not in g:
                        raise InputError(f"{path}: group {n} lacks dataset {key!r}; {REBUILD.format(path=path)}")
                    data[key] = g[key][()]
                pictures = {}
                if images and "images" in g:
                    pictures = {cam: g["images"][cam][()] for cam in g["images"]}
                digests.group(n, g.attrs, data, pictures if images else None)
                init = int(attr_value(g.attrs["init_state_id"]))
                out.append(
                    EpisodeFeatures(
                        task_id=int(attr_value(g.attrs["task_id"])), demo_id=int(attr_value(g.attrs["demo_id"])),
                        instruction=str(attr_value(g.attrs["instruction"])), **data, images=pictures,
                        init_state_id=None if init < 0 else init,
                    )
                )
            _check_digest(path, f, "arrays_sha256", digests.arrays_sha256())
            if images:
                _check_digest(path, f, "images_sha256", digests.images_sha256())
    except OSError as err:
        raise _unreadable(path, err) from None
    return out
