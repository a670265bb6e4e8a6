"""LIBERO-layout demonstration files: one reader for ours and LIBERO's official files.

Layout (as LIBERO's ``scripts/create_dataset.py`` writes it)::

    data/                      attrs: env_name, env_args (JSON), problem_info (JSON),
                                      bddl_file_name, bddl_file_content, macros_image_convention,
                                      num_demos, total
                                      ours also: geocond_task_id, geocond_n_init_states,
                                      geocond_versions (JSON), geocond_camera_size
      demo_N/                  attrs: num_samples, init_state (flattened), model_file (XML)
                                      ours also: init_state_id, seed
        actions      (T, 7)    float64
        states       (T, 1+nq+nv) float64  MuJoCo state flattened as LIBERO stores it
                                           ([time, qpos, qvel], robosuite ``get_state().flatten()``)
        robot_states (T, 9)    gripper qpos (2), eef pos (3), eef quat xyzw (4)
        rewards, dones (T,)    uint8, 1 at the last step
        obs/
          agentview_rgb, eye_in_hand_rgb  (T, H, W, 3) uint8 in robosuite's raw "opengl"
                                          orientation (upright = img[::-1, ::-1])
          ee_pos (T,3), ee_ori (T,3) axis-angle, ee_states (T,6) = [ee_pos, ee_ori],
          gripper_states (T,2), joint_states (T,7)
          geocond_poses (T, 21)           ours only: EE/object/goal poses (geocond.geometry.POSE)

Frame t of a demo is the observation *before* ``actions[t]`` is executed; ``states[t]`` is the
simulator state at that observation. :func:`read_demos` returns images upright.

:func:`write_demos` writes either layout (:data:`DEMO_LAYOUTS`): ``geocond`` (with "ours also"), or
``official``: exactly LIBERO's fields, none of ours, so the demo's scene can only be rebuilt from its
``model_file`` and the file reads as an official one (``read_info(...).ours`` is False).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geocond.errors import InputError
from geocond.files import replacing
from geocond.sim.libero_setup import ensure_libero

LIBERO_SPATIAL_N_INIT_STATES = 50
OBS_KEYS = ("ee_pos", "ee_ori", "ee_states", "gripper_states", "joint_states")
IMAGE_KEYS = {"agentview_rgb": "agentview", "eye_in_hand_rgb": "wrist"}
# How write_demos lays a file out: with geocond's own attrs, or as LIBERO's official files are.
DEMO_LAYOUTS = ("geocond", "official")


@dataclass
class Demo:
    """One demonstration. ``images`` are upright (keys "agentview", "wrist")."""

    actions: np.ndarray
    states: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    obs: dict[str, np.ndarray]
    images: dict[str, np.ndarray] = field(default_factory=dict)
    robot_states: np.ndarray | None = None
    poses: np.ndarray | None = None
    init_state: np.ndarray | None = None
    init_state_id: int | None = None
    seed: int | None = None
    model_file: str | None = None
    # filled by the reader
    demo_id: int | None = None
    task_id: int | None = None
    instruction: str | None = None
    source: str | None = None

    @property
    def num_samples(self) -> int:
        return int(len(self.actions))


def _attr_str(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _demo_index(name: str) -> int:
    try:
        return int(name.split("_", 1)[1])
    except (IndexError, ValueError):
        raise InputError(f"group data/{name}: expected a name 'demo_<N>'") from None


def spatial_task_names() -> list[str]:
    """LIBERO-Spatial task names in benchmark order (task order 0)."""
    ensure_libero()
    from libero.libero.benchmark.libero_suite_task_map import libero_task_map

    return list(libero_task_map["libero_spatial"])


def infer_task_id(attrs, path: str) -> int:
    if "geocond_task_id" in attrs:
        return int(attrs["geocond_task_id"])
    bddl = Path(_attr_str(attrs.get("bddl_file_name", ""))).stem
    names = spatial_task_names()
    if bddl in names:
        return names.index(bddl)
    stem = Path(path).stem.removesuffix("_demo")
    if stem in names:
        return names.index(stem)
    raise InputError(
        f"{path}: cannot tell the LIBERO-Spatial task: data attrs have no geocond_task_id and "
        f"bddl_file_name {bddl!r} / file name {stem!r} match none of {names}"
    )


@dataclass
class DemoFileInfo:
    path: str
    task_id: int
    instruction: str
    problem_info: dict
    bddl_file_name: str
    n_init_states: int
    demo_ids: list[int]
    init_state_ids: dict[int, int | None]
    num_samples: dict[int, int]
    versions: dict
    ours: bool


def read_info(path: str | Path) -> DemoFileInfo:
    """File-level information without loading arrays."""
    import h5py

    path = str(path)
    if not Path(path).is_file():
        raise InputError(f"{path}: demonstration file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise InputError(f"{path}: not a readable HDF5 file ({err})") from None
    with f:
        if "data" not in f:
            raise InputError(f"{path}: missing group 'data' (expected LIBERO's HDF5 layout)")
        attrs = f["data"].attrs
        try:
            problem_info = json.loads(_attr_str(attrs["problem_info"]))
        except KeyError:
            raise InputError(f"{path}: data attrs lack 'problem_info' (LIBERO layout)") from None
        names = sorted((k for k in f["data"] if k.startswith("demo_")), key=_demo_index)
        ids = [_demo_index(n) for n in names]
        init_ids = {
            i: (int(f["data"][n].attrs["init_state_id"]) if "init_state_id" in f["data"][n].attrs else None)
            for i, n in zip(ids, names)
        }
        nsamp = {i: int(f["data"][n]["actions"].shape[0]) for i, n in zip(ids, names)}
        return DemoFileInfo(
            path=path,
            task_id=infer_task_id(attrs, path),
            instruction=str(problem_info.get("language_instruction", "")),
            problem_info=problem_info,
            bddl_file_name=_attr_str(attrs.get("bddl_file_name", "")),
            n_init_states=int(attrs.get("geocond_n_init_states", LIBERO_SPATIAL_N_INIT_STATES)),
            demo_ids=ids,
            init_state_ids=init_ids,
            num_samples=nsamp,
            versions=json.loads(_attr_str(attrs["geocond_versions"])) if "geocond_versions" in attrs else {},
            ours="geocond_task_id" in attrs,
        )


def read_demos(path: str | Path, *, images: bool = True, demo_ids=None) -> list[Demo]:
    """Load demos (all, or those with ``demo_N`` index in ``demo_ids``) from ours or LIBERO's files."""
    import h5py

    info = read_info(path)
    wanted = None if demo_ids is None else {int(i) for i in demo_ids}
    if wanted is not None and not wanted <= set(info.demo_ids):
        raise InputError(f"{path}: demos {sorted(wanted - set(info.demo_ids))} not in file")
    out = []
    with h5py.File(str(path), "r") as f:
        data = f["data"]
        convention = _attr_str(data.attrs.get("macros_image_convention", "opengl"))
        for i in info.demo_ids:
            if wanted is not None and i not in wanted:
                continue
            g = data[f"demo_{i}"]
            for key in ("actions", "states"):
                if key not in g:
                    raise InputError(f"{path}: data/demo_{i} lacks dataset '{key}'")
            actions = np.asarray(g["actions"][()], dtype=np.float64)
            if actions.ndim != 2 or actions.shape[1] != 7:
                raise InputError(f"{path}: data/demo_{i}/actions: expected (T, 7), got {actions.shape}")
            obs = {k: np.asarray(g["obs"][k][()]) for k in OBS_KEYS if "obs" in g and k in g["obs"]}
            imgs = {}
            if images and "obs" in g:
                for k, name in IMAGE_KEYS.items():
                    if k in g["obs"]:
                        a = np.asarray(g["obs"][k][()])
                        imgs[name] = np.ascontiguousarray(a[:, ::-1, ::-1] if convention == "opengl" else a)
            a = g.attrs
            T = len(actions)
            out.append(
                Demo(
                    actions=actions,
                    states=np.asarray(g["states"][()], dtype=np.float64),
                    rewards=np.asarray(g["rewards"][()]) if "rewards" in g else np.zeros(T, np.uint8),
                    dones=np.asarray(g["dones"][()]) if "dones" in g else np.zeros(T, np.uint8),
                    obs=obs,
                    images=imgs,
                    robot_states=np.asarray(g["robot_states"][()]) if "robot_states" in g else None,
                    poses=np.asarray(g["obs"]["geocond_poses"][()]) if "obs" in g and "geocond_poses" in g["obs"] else None,
                    init_state=np.asarray(a["init_state"]) if "init_state" in a else None,
                    init_state_id=int(a["init_state_id"]) if "init_state_id" in a else None,
                    seed=int(a["seed"]) if "seed" in a else None,
                    model_file=_attr_str(a["model_file"]) if "model_file" in a else None,
                    demo_id=i,
                    task_id=info.task_id,
                    instruction=info.instruction,
                    source=str(path),
                )
            )
    return out


def package_versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for name in ("hf-libero", "robosuite", "mujoco", "geocond", "numpy", "h5py"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def write_demos(
    path: str | Path,
    demos: list[Demo],
    *,
    task_id: int,
    instruction: str,
    problem_name: str,
    bddl_file_name: str,
    env_kwargs: dict | None = None,
    n_init_states: int = LIBERO_SPATIAL_N_INIT_STATES,
    camera_size: int | None = None,
    versions: dict | None = None,
    layout: str = "geocond",
) -> None:
    """Write demos in LIBERO's layout (images given upright are stored in LIBERO's orientation);
    ``layout="official"`` leaves out every field of geocond's own (module docstring)."""
    import h5py

    if layout not in DEMO_LAYOUTS:
        raise InputError(f"demos: layout {layout!r}; expected one of {', '.join(DEMO_LAYOUTS)}")
    ours = layout == "geocond"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    bddl_text = Path(bddl_file_name).read_text() if Path(bddl_file_name).is_file() else ""
    with replacing(path) as tmp, h5py.File(tmp, "w") as f:  # renamed over ``path`` once closed
        grp = f.create_group("data")
        grp.attrs["env_name"] = problem_name
        grp.attrs["problem_info"] = json.dumps(
            {"problem_name": problem_name, "domain_name": "robosuite", "language_instruction": instruction}
        )
        grp.attrs["bddl_file_name"] = str(bddl_file_name)
        grp.attrs["bddl_file_content"] = bddl_text
        grp.attrs["macros_image_convention"] = "opengl"
        grp.attrs["env_args"] = json.dumps(
            {"type": 1, "env_name": problem_name, "problem_name": problem_name,
             "bddl_file": str(bddl_file_name), "env_kwargs": env_kwargs or {}}
        )
        if ours:
            grp.attrs["geocond_task_id"] = int(task_id)
            grp.attrs["geocond_n_init_states"] = int(n_init_states)
            grp.attrs["geocond_versions"] = json.dumps(versions or package_versions(), sort_keys=True)
            if camera_size is not None:
                grp.attrs["geocond_camera_size"] = int(camera_size)
        total = 0
        for i, d in enumerate(demos):
            g = grp.create_group(f"demo_{i}")
            T = d.num_samples
            g.create_dataset("actions", data=np.asarray(d.actions, dtype=np.float64))
            g.create_dataset("states", data=np.asarray(d.states, dtype=np.float64))
            rewards = np.zeros(T, np.uint8)
            dones = np.zeros(T, np.uint8)
            if T:
                rewards[-1] = dones[-1] = 1
            g.create_dataset("rewards", data=d.rewards if d.rewards is not None and len(d.rewards) == T else rewards)
            g.create_dataset("dones", data=d.dones if d.dones is not None and len(d.dones) == T else dones)
            if d.robot_states is not None:
                g.create_dataset("robot_states", data=d.robot_states)
            og = g.create_group("obs")
            for k in OBS_KEYS:
                if k in d.obs:
                    og.create_dataset(k, data=d.obs[k])
            for k, name in IMAGE_KEYS.items():
                if name in d.images:
                    og.create_dataset(k, data=np.ascontiguousarray(d.images[name][:, ::-1, ::-1]),
                                      compression="gzip", compression_opts=4)
            if ours and d.poses is not None:
                og.create_dataset("geocond_poses", data=np.asarray(d.poses, dtype=np.float64))
            g.attrs["num_samples"] = T
            if d.init_state is not None:
                g.attrs["init_state"] = np.asarray(d.init_state, dtype=np.float64)
            if d.model_file is not None:
                g.attrs["model_file"] = d.model_file
            if ours and d.init_state_id is not None:
                g.attrs["init_state_id"] = int(d.init_state_id)
            if ours and d.seed is not None:
                g.attrs["seed"] = int(d.seed)
            total += T
        grp.attrs["num_demos"] = len(demos)
        grp.attrs["total"] = total
