"""The training batches: whole demonstrations as token sequences, their chunked targets and loss weights.

Recipe (Sec. 2): whole demonstrations of the three tasks, jointly, one token per query frame after
the instruction prefix (every control step, or every ``open_loop_steps``-th in each of the
demonstration's phases: :class:`EpisodeBatcher`); the head predicts a chunk of K actions at every
token (:func:`chunk_targets`); Gaussian noise on the previous-action input; frozen vision
features computed once per demonstration frame. f0-shuffled's gate features are permuted over the
valid timesteps of each episode with a fixed seed, during training only (the registry says which
conditions do this; nothing here names one).

Gripper-event proximity weighting (our definition; the paper does not give one): a gripper event is
a step where the sign of the commanded gripper action changes (open <-> close). The L1 of a target
action at step s is weighted by ``1 + event_weight * exp(-d_s / event_tau)``, where d_s is the
distance in steps from s to the nearest event of that demonstration. With the defaults (2.0, 3
steps) the action at an event counts three times, and the weight is back to ~1.1 ten steps away.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from geocond.actions import GRIPPER, gripper_events, previous_actions
from geocond.conditions import get_condition
from geocond.contracts import PolicyInputs, TrainingEpisode
from geocond.errors import InputError
from geocond.features import shuffle_valid
from geocond.train.configuration import TrainConfig


def event_distance(actions: np.ndarray) -> np.ndarray:
    """Steps from each step to the nearest gripper event (:func:`geocond.actions.gripper_events`)."""
    events = np.flatnonzero(gripper_events(actions[:, GRIPPER]))
    steps = np.arange(len(actions))
    if len(events) == 0:
        return np.full(len(actions), np.inf)
    return np.abs(steps[:, None] - events[None, :]).min(axis=1).astype(np.float64)


def event_weights(actions: np.ndarray, weight: float, tau: float) -> np.ndarray:
    """Per-step loss weight 1 + weight * exp(-d / tau) (module docstring)."""
    return 1.0 + weight * np.exp(-event_distance(actions) / tau)


def chunk_targets(actions: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """Targets (T, K, 7) with target[t, k] = actions[t + k], and a (T, K) mask of steps in the demo."""
    T = len(actions)
    idx = np.arange(T)[:, None] + np.arange(chunk)[None, :]
    mask = idx < T
    return actions[np.minimum(idx, T - 1)], mask


@dataclass
class Batch:
    inputs: PolicyInputs
    targets: torch.Tensor  # (B, T, K, 7)
    mask: torch.Tensor  # (B, T, K) bool
    weights: torch.Tensor  # (B, T, K)

    def to(self, device: torch.device) -> "Batch":
        if device.type == "cpu":
            return self
        return Batch(self.inputs.to(device), self.targets.to(device), self.mask.to(device), self.weights.to(device))


class EpisodeBatcher:
    """Draws batches of whole token sequences (right-padded) with its own torch.Generator.

    With ``open_loop_steps`` n > 1 a policy is queried every n control steps, so its token
    sequence is the frames t = p, p + n, p + 2n, ... of an episode: the batcher draws an episode
    and a phase p (every phase of every demonstration is a sequence of its own). Each token keeps
    its frame's inputs and full-rate targets (actions t..t+K-1, the last executed actions as the
    previous action), exactly what the rollout feeds at a query frame. The episodes' feature
    families must have been computed at the same interval n
    (:func:`geocond.inputs.training_episodes`): row t then describes the interval since frame
    t - n, the previous token of t's own phase, so every phase's tokens read their own intervals.

    Gate features of conditions that shuffle them in training are permuted once per episode, with
    ``shuffle_seed``, when the batcher is built: a fixed scrambling, the same in every run.
    """

    def __init__(self, episodes: list[TrainingEpisode], condition: str, chunk: int, tokenizer,
                 cfg: TrainConfig, generator: torch.Generator, prev_action_steps: int = 1,
                 open_loop_steps: int = 1, pad_to_longest: bool = False):
        if not episodes:
            raise InputError("training: no demonstrations to train on")
        self.cond = get_condition(condition)  # the registry entry (what the condition feeds where)
        self.cfg = cfg
        self.chunk = chunk
        self.generator = generator
        self.families = self.cond.feature_families
        for ep in episodes:
            for fam in self.families:
                if fam not in ep.features:
                    raise InputError(f"episode {ep.episode_id}: condition {condition!r} needs feature {fam!r}")
        self.episodes = episodes
        self.gate_override: dict[int, np.ndarray] = {}
        if self.cond.shuffle_gate_features_in_training:
            rng = np.random.default_rng(cfg.shuffle_seed)
            for i, ep in enumerate(episodes):
                self.gate_override[i] = shuffle_valid(ep.features[self.cond.gate_features], ep.valid, rng)
        self.instruction_ids, self.instruction_mask = tokenizer.encode([ep.instruction for ep in episodes])
        self._targets = [chunk_targets(ep.actions, chunk) for ep in episodes]
        # Per-step weights laid out like the chunk targets: weight[t, k] is that of step t + k.
        self._weights = [
            chunk_targets(event_weights(ep.actions, cfg.event_weight, cfg.event_tau)[:, None], chunk)[0][..., 0]
            for ep in episodes
        ]
        self.prev_action_steps = int(prev_action_steps)
        self._prev = [previous_actions(ep.actions, self.prev_action_steps) for ep in episodes]
        # (episode, query frames) of every token sequence; with n = 1 one per episode, all frames.
        n = int(open_loop_steps)
        self._sequences = [(i, np.arange(phase, ep.length, n)) for i, ep in enumerate(episodes)
                           for phase in range(min(n, ep.length))]
        # every batch as long as the longest sequence: one shape for a compiled forward
        self.pad_to = max(len(frames) for _, frames in self._sequences) if pad_to_longest else 0

    def features_of(self, i: int, family: str) -> np.ndarray:
        if family == self.cond.gate_features and i in self.gate_override:
            return self.gate_override[i]
        return self.episodes[i].features[family]

    def sample(self) -> Batch:
        return self.batch(torch.randint(len(self._sequences), (self.cfg.batch_size,), generator=self.generator).tolist())

    def batch(self, drawn: list[int]) -> Batch:
        """The batch of token sequences ``drawn`` (indices into every (episode, phase) sequence, the
        episodes' order, phase 0 first); ``sample`` draws them."""
        sequences = [self._sequences[j] for j in drawn]
        idx = [i for i, _ in sequences]
        drawn_length = max(len(frames) for _, frames in sequences)
        T = max(drawn_length, self.pad_to)
        B = len(idx)

        def pad(arrays: list[np.ndarray]) -> torch.Tensor:
            out = np.zeros((B, T) + arrays[0].shape[1:], dtype=np.float32)
            for b, (a, (_, frames)) in enumerate(zip(arrays, sequences)):
                out[b, : len(frames)] = a[frames]
            return torch.from_numpy(out)

        prev = pad([self._prev[i] for i in idx])
        # drawn for the drawn sequences' length, so that padding to a longer one draws the same noise
        noise = torch.zeros_like(prev)
        noise[:, :drawn_length] = torch.randn((B, drawn_length) + prev.shape[2:], generator=self.generator)
        noise *= self.cfg.prev_action_noise_std
        # the gripper command is binary; noise only the arm's motion, in every step of the history
        if self.prev_action_steps:
            noise.view(B, T, self.prev_action_steps, -1)[..., GRIPPER] = 0.0
        targets = pad([self._targets[i][0] for i in idx])
        mask = pad([self._targets[i][1] for i in idx]).bool()
        weights = pad([self._weights[i] for i in idx])
        inputs = PolicyInputs(
            instruction_ids=self.instruction_ids[idx],
            instruction_mask=self.instruction_mask[idx],
            vision=pad([self.episodes[i].vision for i in idx]),
            proprio=pad([self.episodes[i].proprio for i in idx]),
            prev_action=prev + noise,
            features={fam: pad([self.features_of(i, fam) for i in idx]) for fam in self.families},
        )
        return Batch(inputs=inputs, targets=targets, mask=mask, weights=weights)
