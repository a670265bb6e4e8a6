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
                                  demos_file, demos_sha256, max_steps (the clock's H)
    /demo_<N>/             attrs: demo_id, init_state_id (-1 if unknown), task_id, instruction,
                                  num_samples
      actions   (T, 7)  float64      stored demo actions (world frame), as executed: an EE-frame
                                     policy's previous actions rotate them exactly as its rollouts do
      proprio   (T, 8)  float32      EE pos, EE axis-angle, gripper qpos
      poses     (T, 21) float64      geocond.geometry.POSE (ee, obj, goal; pos + quat xyzw)
      valid     (T,)    bool         geocond.geometry.POSE.valid of the poses
      images/agentview, images/wrist  (T, S, S, 3) uint8, upright
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geocond.data.hdf5 import read_demos
from geocond.data.manifest import load_manifest, training_split
from geocond.errors import InputError
from geocond.features import CLOCK_HORIZON_STEPS
from geocond.geometry import POSE
from geocond.hashing import sha256_file
from geocond.sim.configuration import SimConfig
from geocond.sim.env import LiberoTaskEnv

CACHE_VERSION = 2
"""2: no per-frame feature-family datasets (g, rel14, clock) any more. They were the families at a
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


def build_cache(demos_file, manifest_path, task: int, out, sim=None, log=None) -> Path:
    """Write the cache of ``task``'s training demos, rendered with ``sim`` (a SimConfig; default
    SimConfig())."""
    import dataclasses
    import json

    import h5py


    m = load_manifest(manifest_path)
    split = training_split(m, task)
    demos_file = split["file"] if demos_file is None else demos_file  # default: the manifest's file
    sha = sha256_file(demos_file)
    listed = {Path(e["path"]).name: e["sha256"] for e in m["files"]}
    if Path(demos_file).name in listed and listed[Path(demos_file).name] != sha:
        raise InputError(
            f"{demos_file}: sha256 {sha} differs from manifest {manifest_path} ({listed[Path(demos_file).name]})"
        )
    demos = read_demos(demos_file, images=False, demo_ids=split["train_demos"])
    if demos and demos[0].task_id != int(task):
        raise InputError(f"{demos_file}: holds task {demos[0].task_id}, --task is {task}")
    sim = dataclasses.replace(sim or SimConfig(), max_steps=CLOCK_HORIZON_STEPS)
    env = LiberoTaskEnv(int(task), sim)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs.update(
                geocond_cache_version=CACHE_VERSION, task_id=int(task), instruction=env.instruction,
                camera_size=int(sim.camera_size), rendering=json.dumps(sim.rendering(), sort_keys=True),
                demos_file=str(demos_file), demos_sha256=sha,
                max_steps=CLOCK_HORIZON_STEPS,
            )
            for k, demo in enumerate(demos):
                ep = EpisodeFeatures.from_observations(replay_demo(env, demo), demo.actions, env.instruction,
                                                       int(task), int(demo.demo_id))
                g = f.create_group(f"demo_{demo.demo_id}")
                g.attrs.update(
                    demo_id=int(demo.demo_id),
                    init_state_id=-1 if demo.init_state_id is None else int(demo.init_state_id),
                    task_id=int(task), instruction=env.instruction, num_samples=len(demo.actions),
                )
                for name in ("actions", "proprio", "poses"):
                    g.create_dataset(name, data=getattr(ep, name))
                g.create_dataset("valid", data=ep.valid)
                ig = g.create_group("images")
                for name, arr in ep.images.items():
                    ig.create_dataset(name, data=arr, compression="gzip", compression_opts=1)
                print(f"cache: task {task} demo_{demo.demo_id} ({k + 1}/{len(demos)}): "
                      f"{len(demo.actions)} frames", file=log or sys.stderr, flush=True)
        tmp.replace(out)
    finally:
        env.close()
        if tmp.exists():
            tmp.unlink()
    return out


def cache_rendering(path) -> dict:
    """The render settings a cache's images were made with (:meth:`SimConfig.rendering`)."""
    import json

    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: cache file not found")
    with h5py.File(path, "r") as f:
        text = f.attrs.get("rendering")
    if text is None:
        raise InputError(f"{path}: attr 'rendering' missing (a cache made before render settings were "
                         "recorded); rebuild it")
    return json.loads(text)


def load_cache(path, *, images: bool = True) -> list[EpisodeFeatures]:
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: cache file not found")
    out = []
    with h5py.File(path, "r") as f:
        if f.attrs.get("geocond_cache_version") != CACHE_VERSION:
            raise InputError(f"{path}: attr geocond_cache_version is {f.attrs.get('geocond_cache_version')}, "
                             f"expected {CACHE_VERSION} (see CACHE_VERSION); rebuild it with geocond cache")
        names = sorted((k for k in f if k.startswith("demo_")), key=lambda n: int(n.split("_")[1]))
        for n in names:
            g = f[n]
            init = int(g.attrs["init_state_id"])
            out.append(
                EpisodeFeatures(
                    task_id=int(g.attrs["task_id"]), demo_id=int(g.attrs["demo_id"]),
                    instruction=str(g.attrs["instruction"]),
                    actions=g["actions"][()], proprio=g["proprio"][()], poses=g["poses"][()],
                    valid=g["valid"][()],
                    images={k: g["images"][k][()] for k in g["images"]} if images else {},
                    init_state_id=None if init < 0 else init,
                )
            )
    return out
