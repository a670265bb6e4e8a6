"""Replaying a recorded episode: its stored actions re-simulated from its recorded start.

A record names the task, the initial-state id, the seed, the variant and the sim settings
(``eval_settings.sim``); its trajectory (:mod:`geocond.evaluate.trajectory_files`) holds the executed
actions. An episode of an experiment that starts from training (fit, frame) names instead the
training demonstration it started from (``episode``: its ``demo_N`` index; ``start_state``: the
demos file, as the manifest gave its path, and the start's SHA-256), and the replay reads that
demonstration's first state back from the file (:func:`geocond.evaluate.episode.record_start`;
a relative path is relative to the folder the evaluation ran in, as the workflow's jobs all run).
:func:`replay_episode` resets a :class:`geocond.sim.env.LiberoTaskEnv` built with those
settings, starts the scene exactly as the rollout did (:func:`geocond.evaluate.episode.start_scene`:
reset, settling and the layout diagnostic's displacement, or the demonstration's first state,
:mod:`geocond.evaluate.episode`), executes the stored actions one by one
and tracks the stages again, optionally handing every n-th rendered observation to a callback (the
videos, :mod:`geocond.evaluate.videos`). No policy runs: the frame diagnostic's actions are stored in
the world frame, a knockout only changed what the policy read.

Only the cameras and their size differ from the evaluation's settings: rendering reads the
simulator's state and never changes it. The simulator is deterministic given the task, the
initial state (or start state), the seed and the actions on one MuJoCo build, so on the machine that evaluated an
episode its replay reproduces the stored poses bit for bit (the test measures a deviation of 0);
:func:`replay_differences` allows :data:`POSITION_TOLERANCE_M` on every stored position (EE,
object, goal) and on both gripper fingers' joint positions (the trajectory's ``gripper``: an edited
gripper command moves the fingers long before it moves anything else), and
:data:`DISTANCE_TOLERANCE_M` on the minimum EE-object distance, margins for another CPU's rounding
of the same build. Success and the stages must be equal. Each difference names what differs (the
field, the body or finger, the step).

Episode keys (``--episode``): ``FIELD=VALUE`` pairs joined by commas over the record's key fields
(:data:`geocond.records.KEY_FIELDS`: experiment, condition, seed, task, episode and the variant
field), e.g. ``episode=3`` in one cell's file or ``condition=f0,task=4,episode=12`` in a folder; a
bare number is ``episode=N``. A record's full key in that form is :func:`geocond.records.key_text`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from geocond.errors import InputError
from geocond.evaluate.episode import displacement_failure, episode_outcome, record_start, start_scene
from geocond.evaluate.trajectory_files import Trajectory, TrajectoryRecorder, trajectory_of
from geocond.experiments import EXPERIMENTS, get_experiment
from geocond.geometry import POSE
from geocond.records import INT_FIELDS, KEY_FIELDS, EpisodeRecord, key_text, load_records
from geocond.serialization import dataclass_from_dict
from geocond.sim.configuration import SimConfig
from geocond.stages import STAGES, StageTracker

POSITION_TOLERANCE_M = 1e-5
DISTANCE_TOLERANCE_M = 1e-5
REPLAY_CAMERAS = ("agentview", "robot0_eye_in_hand")
# The experiment whose variant each variant field is: it parses that field's values.
_VARIANT_OF = {e.variant_field: e for e in EXPERIMENTS.values() if e.variant_field is not None}


# ---- episode keys -------------------------------------------------------------------------------
def episode_key(rec: EpisodeRecord) -> str:
    """The record's full key as ``--episode`` takes it (``experiment=main,condition=c0,...``)."""
    return key_text(rec)


def parse_episode_key(text: str) -> dict:
    """The key fields ``--episode`` names, with the values a record holds."""
    text = text.strip()
    if text.isdigit():
        return {"episode": int(text)}
    fields = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, value = part.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or name not in KEY_FIELDS or not value:
            raise InputError(f"--episode {text!r}: {part!r} is not FIELD=VALUE with FIELD one of {', '.join(KEY_FIELDS)}")
        if name in INT_FIELDS:
            if not value.isdigit():
                raise InputError(f"--episode {text!r}: {name} must be a whole number, got {value!r}")
            fields[name] = int(value)
        elif name in _VARIANT_OF and _VARIANT_OF[name].variant_kind == "number":
            try:
                fields[name] = _VARIANT_OF[name].parse_variant(value)
            except ValueError:
                raise InputError(f"--episode {text!r}: {name} must be a number, got {value!r}") from None
        else:
            fields[name] = value
    if not fields:
        raise InputError(f"--episode {text!r}: expected FIELD=VALUE pairs (e.g. episode=3) or an episode number")
    return fields


def _matches(rec: EpisodeRecord, fields: dict) -> bool:
    values = rec.key_fields
    return all(values.get(k, object()) == v for k, v in fields.items())


def find_episode(records: list[EpisodeRecord], key: str, where: str) -> EpisodeRecord:
    """The one record of ``records`` that ``key`` names (InputError listing the candidates otherwise)."""
    fields = parse_episode_key(key)
    found = [r for r in records if _matches(r, fields)]
    if len(found) == 1:
        return found[0]
    shown = "\n".join(f"  {episode_key(r)}" for r in (found or records)[:20])
    more = len(found or records) - 20
    if not found:
        raise InputError(f"{where}: no episode matches --episode {key!r}; the records hold:\n{shown}"
                         + (f"\n  ... and {more} more" if more > 0 else ""))
    raise InputError(f"{where}: --episode {key!r} matches {len(found)} episodes; name more fields, e.g.:\n{shown}"
                     + (f"\n  ... and {more} more" if more > 0 else ""))


# ---- re-simulation ------------------------------------------------------------------------------
def replay_sim_config(rec: EpisodeRecord, size: int, cameras=REPLAY_CAMERAS):
    """The record's ``eval_settings.sim`` with the replay's cameras and image size."""
    sim = (rec.extra.get("eval_settings") or {}).get("sim")
    if not isinstance(sim, dict):
        raise InputError(f"{rec.source}: field 'eval_settings.sim' missing; expected the sim settings the "
                         "episode ran with (written by geocond evaluate)")
    return dataclass_from_dict(SimConfig, {**sim, "cameras": list(cameras), "camera_size": int(size)},
                               f"{rec.source}: eval_settings.sim")


@dataclass
class Frame:
    """One rendered observation of a replay: after ``step`` actions (0: the first observation)."""

    images: dict[str, np.ndarray]
    step: int
    steps: int  # of the episode
    stage: str | None  # the last stage reached so far (None: none yet)
    gripper: float | None  # the gripper command of the action just executed (None at step 0)


@dataclass
class ReplayResult:
    outcome: dict  # success, the stages, min_ee_obj_dist (the record's outcome fields)
    steps: int
    trajectory: Trajectory  # the replayed poses (float32, as stored)
    error: str | None  # why the replay stopped early (an invalid displacement), as the rollout said


def _stage_so_far(tracker) -> str | None:
    result = tracker.result()
    reached = [s for s in STAGES if result[s]]
    return reached[-1] if reached else None


def replay_episode(env, rec: EpisodeRecord, traj: Trajectory, on_frame: Callable[[Frame], None] | None = None,
                   frame_every: int = 1) -> ReplayResult:
    """Re-simulate ``rec`` from ``traj``'s actions in ``env`` (built with :func:`replay_sim_config`);
    every ``frame_every``-th observation (and the first and last) goes to ``on_frame``."""
    if env.task_id != rec.task:
        raise InputError(f"{rec.source}: the episode is of task {rec.task}, the replay env of task {env.task_id}")
    if len(traj.poses) == 0:
        raise InputError(f"{rec.source}: {episode_key(rec)} ended before its first observation "
                         f"({rec.error}); there is nothing to replay")
    if frame_every < 1:
        raise InputError(f"frame_every {frame_every}: expected a whole number >= 1")
    exp = get_experiment(rec.experiment)
    variant = exp.episode_variant(rec.level)
    # Fit and frame episodes started at a training demonstration's first state: read it back.
    start = record_start(rec) if exp.init_states == "train" else None
    tracker, recorder = StageTracker(env.cfg.stages), TrajectoryRecorder()
    steps = traj.steps
    obs, disp = start_scene(env, rec.episode, rec.seed, variant, start)
    tracker.update(obs)
    recorder.observed(obs)
    if on_frame is not None:
        on_frame(Frame(obs.images, 0, steps, _stage_so_far(tracker), None))
    error = displacement_failure(variant, disp)
    if error is None:
        for t, action in enumerate(traj.actions, 1):
            show = on_frame is not None and (t % frame_every == 0 or t == steps)
            obs = env.step(action.astype(np.float64), render=show)
            recorder.executed(action)
            recorder.observed(obs)
            tracker.update(obs)
            if show:
                on_frame(Frame(obs.images, t, steps, _stage_so_far(tracker), float(action[6])))
    return ReplayResult(episode_outcome(tracker, error), steps, recorder.result(), error)


def replay_differences(rec: EpisodeRecord, stored: Trajectory, replayed: ReplayResult) -> list[str]:
    """How a replay differs from its record and stored trajectory beyond the tolerances (empty: none)."""
    problems = []
    for name in ("success",) + STAGES:
        if replayed.outcome[name] != rec.stage(name):
            problems.append(f"{name}: {rec.stage(name)} recorded, {replayed.outcome[name]} replayed")
    if rec.steps != stored.steps:
        problems.append(f"steps: {rec.steps} recorded, {stored.steps} actions stored")
    a, b = rec.min_ee_obj_dist, replayed.outcome["min_ee_obj_dist"]
    if (a is None) != (b is None) or (a is not None and abs(a - b) > DISTANCE_TOLERANCE_M):
        problems.append(f"min_ee_obj_dist: {a} recorded, {b} replayed (tolerance {DISTANCE_TOLERANCE_M} m)")
    if replayed.trajectory.poses.shape != stored.poses.shape:
        problems.append(f"poses: {len(stored.poses)} observations stored, {len(replayed.trajectory.poses)} replayed")
    else:
        dev = position_deviation(stored, replayed.trajectory)
        if dev > POSITION_TOLERANCE_M:
            body, step = _largest_position_deviation(stored, replayed.trajectory)
            problems.append(f"positions deviate by up to {dev:.3g} m from the stored ones (the {_BODY_NAMES[body]} "
                            f"after step {step}; tolerance {POSITION_TOLERANCE_M} m)")
    if replayed.trajectory.gripper.shape != stored.gripper.shape:
        problems.append(f"gripper: {len(stored.gripper)} finger positions stored, "
                        f"{len(replayed.trajectory.gripper)} replayed")
    else:
        dev = gripper_deviation(stored, replayed.trajectory)
        if dev > POSITION_TOLERANCE_M:
            finger, step = _largest_gripper_deviation(stored, replayed.trajectory)
            first = _first_gripper_deviation(stored, replayed.trajectory)
            problems.append(f"gripper finger positions deviate by up to {dev:.3g} m from the stored ones (the "
                            f"{_FINGER_NAMES[finger]} after step {step}"
                            + (f"; beyond the tolerance from step {first} on" if first != step else "")
                            + f"; tolerance {POSITION_TOLERANCE_M} m)")
    return problems


_BODY_NAMES = {"ee": "end effector", "obj": "object", "goal": "goal"}
_FINGER_NAMES = ("left finger", "right finger")


def _position_differences(a: Trajectory, b: Trajectory) -> np.ndarray:
    """(T + 1, bodies) the largest coordinate difference of each body's position per observation (m)."""
    return np.stack([np.max(np.abs(a.poses[:, POSE.pos(body)].astype(np.float64)
                                   - b.poses[:, POSE.pos(body)].astype(np.float64)), axis=1)
                     for body in POSE.bodies], axis=1)


def position_deviation(a: Trajectory, b: Trajectory) -> float:
    """The largest difference of any stored position (EE, object, goal) between two trajectories (m)."""
    if not len(a.poses):
        return 0.0
    return float(np.max(_position_differences(a, b)))


def _largest_position_deviation(a: Trajectory, b: Trajectory) -> tuple[str, int]:
    """The body and the step (0: the first observation) of the largest position difference."""
    step, body = np.unravel_index(np.argmax(_position_differences(a, b)), (len(a.poses), len(POSE.bodies)))
    return POSE.bodies[int(body)], int(step)


def _gripper_differences(a: Trajectory, b: Trajectory) -> np.ndarray:
    """(T + 1, 2) the difference of each finger's joint position per observation (m)."""
    return np.abs(a.gripper.astype(np.float64) - b.gripper.astype(np.float64))


def gripper_deviation(a: Trajectory, b: Trajectory) -> float:
    """The largest difference of either gripper finger's joint position (the stored ``gripper``,
    each finger's opening in m) between two trajectories (m)."""
    if not len(a.gripper):
        return 0.0
    return float(np.max(_gripper_differences(a, b)))


def _largest_gripper_deviation(a: Trajectory, b: Trajectory) -> tuple[int, int]:
    step, finger = np.unravel_index(np.argmax(_gripper_differences(a, b)), a.gripper.shape)
    return int(finger), int(step)


def _first_gripper_deviation(a: Trajectory, b: Trajectory) -> int:
    return int(np.flatnonzero(np.max(_gripper_differences(a, b), axis=1) > POSITION_TOLERANCE_M)[0])


def final_object_deviation(a: Trajectory, b: Trajectory) -> float:
    """Distance between the object's last positions in two trajectories (m)."""
    obj = POSE.pos("obj")
    return float(np.linalg.norm(a.poses[-1, obj].astype(np.float64) - b.poses[-1, obj].astype(np.float64)))


def load_episode(records_path, key: str) -> tuple[EpisodeRecord, Trajectory]:
    """The record ``key`` names in a ``.jsonl`` file or folder, with its stored trajectory."""
    records = load_records([records_path])
    rec = find_episode(records, key, str(records_path))
    return rec, trajectory_of(rec)
