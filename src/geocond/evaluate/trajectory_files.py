"""Every episode's trajectory: what a replay needs beside the record (no torch, no simulator).

For each episode the rollout stores, in ``<cell>.traj.npz`` beside the cell's ``<cell>.jsonl``
(NumPy's compressed ``.npz``, read without pickle):

* ``actions`` (T, 7) float32: the actions handed to ``env.step``, in the world frame (after the
  frame diagnostic's mapping back and :func:`geocond.actions.executed_action`). The rollout
  executes exactly these float32 values (:func:`stored_action`), so a replay feeds the simulator
  the numbers it saw, bit for bit;
* ``poses`` (T + 1, 21) float32: :data:`geocond.geometry.POSE` rows in the world frame (EE,
  object, goal), row 0 the first observation (after reset, settling and any displacement), row
  t the observation after step t; (0, 21) for an episode that failed before its first observation;
* ``gripper`` (T + 1, 2) float32: the finger joint positions of the same observations.

With the record's identity (task, initial-state id, seed, variant) and ``eval_settings.sim`` these
determine the episode (:mod:`geocond.evaluate.replay`). The file holds ``keys`` (one JSON list of
the record's :func:`geocond.records.identity_key` per episode, in the cell's record order) and the
arrays ``actions_<i>``, ``poses_<i>``, ``gripper_<i>`` of episode i.

While a cell runs, each episode's trajectory is a chunk of its own beside the ``.partial``
records (:class:`geocond.evaluate.partial.CellOutput`), written before its record and holding a copy
of it, so a resumed cell reuses a record only together with the trajectory made with it.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geocond.errors import InputError
from geocond.files import write_with
from geocond.geometry import POSE

FORMAT = "geocond-trajectories/1"
ARRAYS = ("actions", "poses", "gripper")
WIDTHS = {"actions": 7, "poses": POSE.dim, "gripper": 2}


def stored_action(action) -> np.ndarray:
    """``action`` rounded to float32 (what the trajectory stores), as the float64 array to execute."""
    return np.asarray(action, dtype=np.float64).astype(np.float32).astype(np.float64)


@dataclass
class Trajectory:
    actions: np.ndarray  # (T, 7) float32
    poses: np.ndarray  # (T + 1, 21) float32, or (0, 21)
    gripper: np.ndarray  # (T + 1, 2) float32, or (0, 2)

    @property
    def steps(self) -> int:
        return int(len(self.actions))

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in ARRAYS}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], where: str) -> Trajectory:
        values = {}
        for name in ARRAYS:
            if name not in arrays:
                raise InputError(f"{where}: missing array '{name}'")
            a = np.asarray(arrays[name])
            if a.ndim != 2 or a.shape[1] != WIDTHS[name] or a.dtype != np.float32:
                raise InputError(f"{where}: array '{name}' has shape {a.shape} and dtype {a.dtype}; "
                                 f"expected (N, {WIDTHS[name]}) float32")
            values[name] = a
        t, n = len(values["actions"]), len(values["poses"])
        if len(values["gripper"]) != n or not (n == t + 1 or (n == 0 and t == 0)):
            raise InputError(f"{where}: {t} actions with {n} poses and {len(values['gripper'])} gripper rows; "
                             "expected one observation more than actions (or none of either)")
        return cls(**values)


class TrajectoryRecorder:
    """Collects one episode's trajectory: ``observed(obs)`` for every observation the stages see,
    ``executed(action)`` for every action ``env.step`` executed (called once that step returned,
    so every stored action has the observation after it)."""

    def __init__(self):
        self._actions: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._gripper: list[np.ndarray] = []

    def observed(self, obs) -> None:
        self._poses.append(np.asarray(obs.poses(), dtype=np.float32))
        self._gripper.append(np.asarray(obs.gripper_qpos, dtype=np.float32).reshape(2))

    def executed(self, action) -> None:
        self._actions.append(np.asarray(action, dtype=np.float32).reshape(7))

    def result(self) -> Trajectory:
        actions = np.array(self._actions, dtype=np.float32).reshape(-1, 7)
        poses = np.array(self._poses, dtype=np.float32).reshape(-1, WIDTHS["poses"])
        gripper = np.array(self._gripper, dtype=np.float32).reshape(-1, 2)
        return Trajectory(actions, poses, gripper)


def trajectory_path(records_path) -> Path:
    """``.../task0.jsonl`` -> ``.../task0.traj.npz``."""
    p = Path(records_path)
    stem = p.name[: -len(".jsonl")] if p.name.endswith(".jsonl") else p.name
    return p.with_name(stem + ".traj.npz")


def _key_text(key: tuple) -> str:
    return json.dumps(list(key))


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    write_with(path, lambda tmp: np.savez_compressed(tmp, **arrays))


def write_trajectories(path, episodes: list[tuple[tuple, Trajectory]]) -> None:
    """One cell's trajectories, (identity key, trajectory) in record order, written atomically."""
    arrays: dict[str, np.ndarray] = {"format": np.array(FORMAT),
                                     "keys": np.array([_key_text(k) for k, _ in episodes], dtype=str)}
    for i, (_, traj) in enumerate(episodes):
        for name, a in traj.arrays().items():
            arrays[f"{name}_{i}"] = a
    _atomic_savez(Path(path), arrays)


def _load(path: Path, what: str) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise InputError(f"{path}: no such {what} file")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise InputError(f"{path}: not a readable {what} file ({err})") from None


def read_trajectories(path) -> dict[tuple, Trajectory]:
    """A cell's trajectories by identity key (:func:`geocond.records.identity_key`)."""
    path = Path(path)
    data = _load(path, "trajectories")
    if "format" not in data or str(data["format"]) != FORMAT or "keys" not in data:
        raise InputError(f"{path}: expected a {FORMAT} file (arrays 'format', 'keys', actions_<i>, ...)")
    out: dict[tuple, Trajectory] = {}
    for i, text in enumerate(data["keys"].tolist()):
        key = tuple(json.loads(text))
        out[key] = Trajectory.from_arrays({n: data.get(f"{n}_{i}") for n in ARRAYS if f"{n}_{i}" in data},
                                          f"{path}: episode {i} {text}")
    return out


def records_file(rec) -> Path:
    """The ``.jsonl`` a record was read from (its ``source`` is ``file:line``)."""
    return Path(rec.source.rsplit(":", 1)[0])


def trajectory_of(rec, cache: dict | None = None) -> Trajectory:
    """The stored trajectory of a record read from disk (``<cell>.traj.npz`` beside its file)."""
    path = trajectory_path(records_file(rec))
    cache = {} if cache is None else cache
    if path not in cache:
        if not path.is_file():
            raise InputError(f"{path}: no trajectories beside {records_file(rec)} (cells evaluated before "
                             "trajectories were stored cannot be replayed; rerun the cell)")
        cache[path] = read_trajectories(path)
    key = rec.identity
    if key not in cache[path]:
        raise InputError(f"{path}: no trajectory for the record at {rec.source}; expected one per record")
    return cache[path][key]


# ---- the chunks of a running cell ---------------------------------------------------------------
def write_chunk(path, record: dict, traj: Trajectory) -> None:
    """One episode's trajectory with a copy of its record, written atomically."""
    _atomic_savez(Path(path), {"format": np.array(FORMAT), "record": np.array(json.dumps(record)),
                               **traj.arrays()})


def read_chunk(path) -> tuple[dict, Trajectory]:
    path = Path(path)
    data = _load(path, "trajectory chunk")
    if "record" not in data:
        raise InputError(f"{path}: expected a trajectory chunk (array 'record' missing)")
    return json.loads(str(data["record"])), Trajectory.from_arrays(data, str(path))
