"""The data that passes between the study's layers, torch-free at import.

:class:`TrainingEpisode` is one demonstration as the trainer consumes it (made by
:func:`geocond.inputs.training_episodes` from the frame cache); :class:`PolicyInputs` is a batch of
a policy's per-token inputs (made by the trainer's batcher from training episodes and by the
rollout's input encoders from live observations), which every policy's ``forward`` and ``step``
read. Their tensors are torch's, but nothing here imports torch: a layer that only passes them on
does not pay for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from geocond.errors import InputError
from geocond.features import FEATURE_DIMS

if TYPE_CHECKING:
    import torch


@dataclass
class TrainingEpisode:
    """One demonstration, as the trainer consumes it (arrays are per control step, length T)."""

    episode_id: str
    task: int
    instruction: str
    actions: np.ndarray  # (T, 7)
    proprio: np.ndarray  # (T, P)
    vision: np.ndarray  # (T, cameras * D_v)
    features: dict[str, np.ndarray]  # family -> (T, d)
    valid: np.ndarray  # (T,) bool: poses valid at that frame

    def __post_init__(self) -> None:
        T = len(self.actions)
        for name in ("proprio", "vision", "valid"):
            if len(getattr(self, name)) != T:
                raise InputError(f"episode {self.episode_id}: {name} has {len(getattr(self, name))} steps, actions {T}")
        for fam, arr in self.features.items():
            if arr.shape != (T, FEATURE_DIMS[fam]):
                raise InputError(f"episode {self.episode_id}: feature {fam!r} has shape {arr.shape}; expected {(T, FEATURE_DIMS[fam])}")

    @property
    def length(self) -> int:
        return len(self.actions)


@dataclass
class PolicyInputs:
    """Batched inputs. T = control steps; all float tensors share one dtype/device.

    instruction_ids (B, L) long: the tokenized instruction (left-padded); may be None for ``step``.
    instruction_mask (B, L) bool: True on real tokens (None: no padding).
    vision (B, T, num_cameras * vision_dim): pooled frozen vision features, agent-view then wrist.
    proprio (B, T, proprio_dim). prev_action (B, T, prev_action_steps * action_dim).
    features: feature family ("g", "rel14", "clock") -> (B, T, FEATURE_DIMS[family]); the policy
        uses only the families its condition consumes (others are ignored).
    """

    instruction_ids: torch.Tensor | None
    vision: torch.Tensor
    proprio: torch.Tensor
    prev_action: torch.Tensor
    features: dict[str, torch.Tensor] = field(default_factory=dict)
    instruction_mask: torch.Tensor | None = None

    def to(self, device=None, dtype=None) -> "PolicyInputs":
        def mv(t, floating=True):
            if t is None:
                return None
            return t.to(device=device, dtype=dtype if floating and dtype is not None else None)

        return PolicyInputs(
            instruction_ids=mv(self.instruction_ids, False),
            vision=mv(self.vision),
            proprio=mv(self.proprio),
            prev_action=mv(self.prev_action),
            features={k: mv(v) for k, v in self.features.items()},
            instruction_mask=mv(self.instruction_mask, False),
        )
