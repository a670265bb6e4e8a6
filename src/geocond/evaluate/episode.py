"""How an episode starts and what its outcome is: shared by the rollout and its replay.

:func:`start_scene` starts the simulator where the episode starts: a held-out experiment's episode
at a benchmark initial state (reset with the episode's seed, settled), with its variant's
displacement (the layout diagnostic); an experiment that starts from training (the fit check, the
frame diagnostic: ``init_states == "train"`` in :data:`geocond.experiments.EXPERIMENTS`) at a
training demonstration's own first simulator state (:class:`DemoStart`). :func:`episode_outcome`
turns the stage tracker into the record's outcome fields.
:func:`geocond.evaluate.rollout.run_episode` and :func:`geocond.evaluate.replay.replay_episode`
both use them, so a replay starts from the state the rollout started from and judges it by the same
rules. No torch here: a replay runs no policy.

A training start is recorded on the episode (:meth:`DemoStart.to_record`): its ``episode`` is the
demonstration's index (``demo_N`` of the task's demos file), its ``start_state`` names the file
(the path as the manifest gives it) and the SHA-256 of what the start is made of
(:attr:`DemoStart.sha256`), so that the replay reads the same state back from that file
(:func:`record_start`) and refuses a file whose demo no longer starts there.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from geocond.data.hdf5 import read_demos
from geocond.errors import InputError
from geocond.sim.displace import displace_object
from geocond.stages import STAGES


@dataclass(frozen=True, eq=False)
class DemoStart:
    """Where a training demonstration started: its first simulator state (``states[0]``) and what
    rebuilds its scene (``init_state_id`` and ``seed`` for our demos, ``model_file`` for official
    ones; :meth:`geocond.sim.env.LiberoTaskEnv.start_from_state`)."""

    demos_file: str  # as the manifest gives it
    demo: int  # demo_N
    state: np.ndarray  # (1 + nq + nv,) float64: [time, qpos, qvel]
    init_state_id: int | None = None
    seed: int | None = None
    model_file: str | None = None

    @classmethod
    def of(cls, demo, demos_file) -> DemoStart:
        """The start of a :class:`geocond.data.hdf5.Demo` read from ``demos_file``."""
        if len(demo.states) == 0:
            raise InputError(f"{demos_file}: data/demo_{demo.demo_id} has no states; it has no first state to start from")
        ours = demo.init_state_id is not None and demo.seed is not None
        if not ours and not demo.model_file:
            raise InputError(f"{demos_file}: data/demo_{demo.demo_id} has neither init_state_id/seed nor model_file; "
                             "cannot rebuild its scene")
        return cls(str(demos_file), int(demo.demo_id), np.asarray(demo.states[0], dtype=np.float64).copy(),
                   int(demo.init_state_id) if ours else None, int(demo.seed) if ours else None,
                   None if ours else demo.model_file)

    @property
    def sha256(self) -> str:
        """SHA-256 of the start: the state's float64 bytes and what rebuilds the scene."""
        h = hashlib.sha256(json.dumps({"init_state_id": self.init_state_id, "seed": self.seed}).encode())
        h.update(np.ascontiguousarray(self.state, dtype="<f8").tobytes())
        if self.model_file is not None:
            h.update(self.model_file.encode())
        return h.hexdigest()

    def to_record(self) -> dict:
        """The record's ``start_state`` field."""
        return {"demos_file": self.demos_file, "init_state_id": self.init_state_id, "sha256": self.sha256}

    def start(self, env, seed: int):
        """Start ``env`` here (``seed``: the episode's; our demos' scenes take their own seed)."""
        return env.start_from_state(self.state, init_state_id=self.init_state_id,
                                    seed=self.seed if self.seed is not None else seed, model_file=self.model_file)


def load_demo_starts(demos_file, demo_ids) -> list[DemoStart]:
    """The starts of demos ``demo_ids`` (``demo_N`` indices) of ``demos_file``, in that order."""
    ids = [int(i) for i in demo_ids]
    by_id = {d.demo_id: d for d in read_demos(demos_file, images=False, demo_ids=ids)}
    return [DemoStart.of(by_id[i], demos_file) for i in ids]


def record_start(rec) -> DemoStart:
    """The start a training-start record's episode was rolled out from, read back from its demos
    file; InputError when the record names none or the file's demo no longer starts there."""
    start = rec.extra.get("start_state")
    if not isinstance(start, dict) or not isinstance(start.get("demos_file"), str) or "sha256" not in start:
        raise InputError(f"{rec.source}: field 'start_state' missing; a {rec.experiment} episode starts from a "
                         "training demonstration's first state, which its record names (re-evaluate the cell)")
    path = start["demos_file"]
    try:
        (found,) = load_demo_starts(path, [rec.episode])
    except InputError as err:
        raise InputError(f"{rec.source}: the episode started from demo_{rec.episode} of {path} (a path relative to "
                         f"the folder geocond evaluate ran in), which cannot be read: {err}") from None
    if found.sha256 != start["sha256"]:
        raise InputError(f"{rec.source}: demo_{rec.episode} of {path} no longer starts where the episode started "
                         f"(start sha256 {found.sha256}, recorded {start['sha256']}); the file changed")
    return found


def start_scene(env, episode: int, seed: int, variant, start: DemoStart | None = None) -> tuple:
    """Start episode ``episode`` with ``seed``: ``(first observation, Displacement or None)``.
    Without ``start``: reset to benchmark initial state ``episode`` (settled) and apply
    ``variant``'s displacement. With ``start`` (a training demonstration's): start at its first
    state, unsettled (:meth:`geocond.sim.env.LiberoTaskEnv.start_from_state`). The rollout and its
    replay (:mod:`geocond.evaluate.replay`) both start here, so they start from the same state."""
    if start is not None:
        if variant.shift_cm is not None:
            raise InputError("a displacement (the layout diagnostic) starts from a benchmark initial state, "
                             "not from a training demonstration's")
        return start.start(env, seed), None
    obs = env.reset(episode, seed=seed)
    if variant.shift_cm is None:
        return obs, None
    disp = displace_object(env, variant.shift_cm, episode)
    return env.observe(), disp


def displacement_failure(variant, disp) -> str | None:
    """Why an episode cannot start after its displacement (None: it can)."""
    if disp is None or disp.valid:
        return None
    # No clean placement in any direction (displace.py): a failure, with the reason.
    return f"displacement of {float(variant.shift_cm)} cm invalid: {'; '.join(disp.reasons)}"


def episode_outcome(tracker, error: str | None) -> dict:
    """The record's outcome fields from an episode's stage tracker (rollouts and replays alike)."""
    stages = tracker.result()
    success = bool(stages[STAGES[-1]]) and error is None  # the last stage is the task's success
    out = {"success": success, **{s: bool(stages[s]) for s in STAGES}}
    out[STAGES[-1]] = success
    dist = stages["min_ee_obj_dist"]
    out["min_ee_obj_dist"] = float(dist) if np.isfinite(dist) else None
    return out
