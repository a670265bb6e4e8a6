"""What a policy reads: its per-step inputs, from a cached demonstration (training) and from a live
observation (rollouts), by one implementation for both: the state vectors of :data:`INPUTS` and the
feature families of :mod:`geocond.features`. :func:`training_episodes` builds the trainer's
episodes from them; the rollout's encoders (:mod:`geocond.evaluate.encoders`) call the same
functions on each observation.

One :data:`INPUTS` entry per kind of input:

``scene``           the study's conditions: both cameras' frozen vision features, the env's 8-d
                    proprio, the previous action and the feature families the condition consumes
                    (:mod:`geocond.features`, at the policy's frames, ``open_loop_steps`` control
                    steps apart: in training from the cache's poses, actions and valid mask, in
                    rollouts online, by the same functions; the gate's knockout is the rollout's,
                    :mod:`geocond.evaluate.encoders`).
``absolute``  (22) world-frame state: EE position (3), EE axis-angle (3), gripper finger
                    qpos (2) -- the env's proprio -- then object position (3) + quaternion (4) and
                    goal position (3) + quaternion (4), with sign-continuous quaternions
                    (:class:`geocond.geometry.QuatSigns`).
``relative``  (16) the 14-d relative geometry (object and goal in the EE frame) and the
                    gripper qpos (2): invariant under a frame relabeling.

The previous-action input (the last N executed actions, :func:`geocond.actions.previous_actions`)
is given in the policy's action frame (:data:`geocond.actions.ACTION_FRAMES`): in training
``actions[t]`` is converted with the EE orientation of frame t, so the trainer's previous action
``actions[t-1]`` is the action executed at t-1 in the policy's own frame, which is exactly what
:class:`geocond.evaluate.rollout.PolicyRunner` feeds back.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from geocond.actions import ACTION_FRAMES
from geocond.contracts import TrainingEpisode
from geocond.errors import InputError
from geocond.features import compute_features, prev_gripper_commands, relative_geometry_of
from geocond.geometry import POSE, POSE_DIM, PROPRIO, QuatSigns, quat_normalize, quat_to_axisangle


def absolute_state(poses, gripper_qpos) -> np.ndarray:
    """(T, 22) from (T, 21) poses whose quaternions are sign-continuous and (T, 2) gripper qpos."""
    s = POSE.split(np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM))
    grip = np.asarray(gripper_qpos, dtype=np.float64).reshape(-1, 2)
    return np.concatenate(
        [s["ee_pos"], quat_to_axisangle(s["ee_quat"]), grip,
         s["obj_pos"], quat_normalize(s["obj_quat"]), s["goal_pos"], quat_normalize(s["goal_quat"])],
        axis=-1,
    )


def relative_state(poses, gripper_qpos) -> np.ndarray:
    """(T, 16): the 14-d relative geometry (EE frame) and the (T, 2) gripper qpos."""
    grip = np.asarray(gripper_qpos, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([relative_geometry_of(poses), grip], axis=-1)


@dataclass(frozen=True)
class InputKind:
    """One kind of policy input. ``state``: ``fn(poses (T,21), gripper_qpos (T,2)) -> (T, width)``
    for the state-only kinds, None for ``scene``; ``continuous_signs``: apply
    :class:`~geocond.geometry.QuatSigns` to the poses first."""

    name: str
    width: int | None  # the proprio width it feeds (None: the data's, 8 for the env's proprio)
    needs_vision: bool
    state: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None
    continuous_signs: bool = False

    def state_vector(self, poses, gripper_qpos, signs: QuatSigns | None = None) -> np.ndarray:
        """(T, width) state of consecutive frames of one episode. ``signs`` carries the quaternion
        signs across calls (rollouts); without it the frames are taken as a whole episode."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM)
        if self.continuous_signs:
            poses = (signs if signs is not None else QuatSigns()).apply(poses)
        return self.state(poses, gripper_qpos)


INPUTS: dict[str, InputKind] = {
    k.name: k
    for k in (
        InputKind("scene", None, needs_vision=True),
        InputKind("absolute", 22, needs_vision=False, state=absolute_state, continuous_signs=True),
        InputKind("relative", 16, needs_vision=False, state=relative_state),
    )
}


# ---------------------------------------------------------------------------------------------
# Training episodes (from the frame cache)
# ---------------------------------------------------------------------------------------------
def training_episodes(spec, cache_episodes, vision: dict[str, np.ndarray] | None = None, source: str = "",
                      interval: int = 1) -> list:
    """Trainer episodes (:class:`geocond.contracts.TrainingEpisode`) of one policy
    (:class:`geocond.policies.PolicySpec`) from cached demonstrations
    (:class:`geocond.data.cache.EpisodeFeatures`); ``vision``: ``demo_<N>`` -> (T, cameras * D_v)
    for the kinds that need it; ``source`` names the files in messages; ``interval``: the policy's
    ``open_loop_steps``, the control steps between its frames. ``scene``: every feature family of
    every frame t as the token at t reads it (:func:`geocond.features.compute_features` at
    ``interval``, from the cached float64 poses, the gripper commands of the cached actions and
    the valid mask; then float32). State kinds: vision (T, 0), proprio = the state vector (all
    zero on invalid frames), actions in the policy's action frame, no features."""
    kind = INPUTS[spec.inputs]
    frame = ACTION_FRAMES[spec.action_frame]
    out = []
    for ep in cache_episodes:
        name = f"demo_{ep.demo_id}"
        actions = np.asarray(ep.actions, dtype=np.float64)
        T = len(actions)
        poses = np.asarray(ep.poses, dtype=np.float64)
        if poses.shape != (T, POSE_DIM):
            raise InputError(f"{name}: poses {poses.shape}; expected {(T, POSE_DIM)}")
        valid = np.asarray(ep.valid, dtype=bool)
        if kind.needs_vision:
            if vision is None or name not in vision:
                raise InputError(f"{source or 'vision features'}: no vision features for {name} of task {ep.task_id}")
            computed = compute_features(poses, prev_gripper_commands(actions), valid, interval=interval)
            proprio, features = np.asarray(ep.proprio, dtype=np.float32), {
                fam: arr.astype(np.float32) for fam, arr in computed.items()}
            frames_vision = np.asarray(vision[name], dtype=np.float32)
        else:
            grip = np.asarray(ep.proprio, dtype=np.float64)[:, PROPRIO.gripper]
            state = np.zeros((T, kind.width))
            state[valid] = kind.state_vector(poses[valid], grip[valid])
            proprio, features = state.astype(np.float32), {}
            frames_vision = np.zeros((T, 0), dtype=np.float32)
        ee_quat = np.where(valid[:, None], poses[:, POSE.quat("ee")], [0.0, 0.0, 0.0, 1.0])
        out.append(
            TrainingEpisode(
                episode_id=f"task{ep.task_id}/{name}",
                task=int(ep.task_id),
                instruction=str(ep.instruction),
                actions=frame.to_policy(actions, ee_quat).astype(np.float32),
                proprio=proprio,
                vision=frames_vision,
                features=features,
                valid=valid,
            )
        )
    return out
