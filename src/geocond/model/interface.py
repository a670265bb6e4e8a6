"""The one interface every geocond policy implements (cf. LeRobot's ``PreTrainedPolicy``).

A policy maps a batch of per-step inputs (:class:`geocond.contracts.PolicyInputs`) to a chunk
of K actions per step, ``(B, T, K, action_dim)``, trained with a full-sequence ``forward`` and
rolled out with ``start_episode`` + ``step`` (one control step at a time, any recurrent state kept
in the returned episode state). ``save_pretrained`` writes safetensors plus a JSON config;
``from_pretrained`` reads them back. The trainer and the rollout runner use nothing else.
"""

from __future__ import annotations

import abc
from pathlib import Path

from torch import nn

from geocond.errors import InputError


def load_weights(path: Path, what: str) -> dict:
    """The tensors of a saved policy's safetensors file, or one message naming the file."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: missing {what} (the policy folder {path.parent} is incomplete; retrain it)")
    try:
        return load_file(path)
    except (SafetensorError, OSError, ValueError) as err:
        raise InputError(f"{path}: {what} unreadable ({err}); retrain the policy") from None


class PreTrainedPolicy(nn.Module, abc.ABC):
    """``config`` is the policy's config dataclass (``condition``, ``chunk``, ``open_loop_steps``,
    ``action_dim``, ``proprio_dim``, ``seed``, ...)."""

    config: object

    @abc.abstractmethod
    def forward(self, inputs):
        """Actions (B, T, K, action_dim) for every step of a batch of episodes."""

    @abc.abstractmethod
    def start_episode(self, instruction_ids, instruction_mask=None):
        """Begin one episode; returns the state ``step`` advances."""

    @abc.abstractmethod
    def step(self, state, step_inputs):
        """One query of one episode (B = T = 1): the action chunk (K, action_dim); the caller
        executes its first ``config.open_loop_steps`` actions."""

    @abc.abstractmethod
    def save_pretrained(self, directory) -> Path:
        """Write the trainable weights (safetensors) and the config (JSON) to ``directory``."""

    @property
    def device(self):
        return next(self.parameters()).device

    def trainable_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)
