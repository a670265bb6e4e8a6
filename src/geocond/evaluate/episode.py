"""How an episode starts and what its outcome is: shared by the rollout and its replay.

:func:`start_scene` resets the simulator to the episode's initial state and seed and applies its
variant's displacement (the layout diagnostic); :func:`episode_outcome` turns the stage tracker
into the record's outcome fields. :func:`geocond.evaluate.rollout.run_episode` and
:func:`geocond.evaluate.replay.replay_episode` both use them, so a replay starts from the state the
rollout started from and judges it by the same rules. No torch here: a replay runs no policy.
"""

from __future__ import annotations

import numpy as np

from geocond.sim.displace import displace_object
from geocond.stages import STAGES


def start_scene(env, episode: int, seed: int, variant) -> tuple:
    """Reset to initial state ``episode`` with ``seed`` and apply ``variant``'s displacement:
    ``(first observation, Displacement or None)``. The rollout and its replay
    (:mod:`geocond.evaluate.replay`) both start here, so they start from the same state."""
    obs = env.reset(episode, seed=seed)
    if variant.shift_cm is None:
        return obs, None
    disp = displace_object(env, variant.shift_cm, episode)
    return env.observe(), disp


def displacement_failure(variant, disp) -> str | None:
    """Why an episode cannot start after its displacement (None: it can)."""
    if disp is None or disp.valid:
        return None
    # No clean placement on any diagonal (displace.py): a failure, with the reason.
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
