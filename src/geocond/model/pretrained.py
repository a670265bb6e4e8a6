"""The one interface every geocond policy implements (cf. LeRobot's ``PreTrainedPolicy``).

A policy maps a batch of per-token inputs (:class:`geocond.contracts.PolicyInputs`) to a chunk
of K actions per token, ``(B, T, K, action_dim)``, trained with a full-sequence ``forward`` and
rolled out with ``start_episode`` + ``step`` (one query at a time, any recurrent state kept in the
returned episode state). ``save_pretrained`` writes the folder of
:mod:`geocond.model.saved_policy` (one ``config.json`` plus safetensors); ``from_pretrained``, on
this base, reads it back for every model. The trainer and the rollout runner use nothing else.
"""

from __future__ import annotations

import abc
from pathlib import Path
from typing import ClassVar

from torch import nn

from geocond.errors import InputError
from geocond.files import replacing_folder
from geocond.model.configuration_base import PolicyConfigBase
from geocond.model.saved_policy import BackboneIdentity, SavedPolicyConfig, weight_hashes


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


def load_module_weights(module: nn.Module, path: Path, what: str) -> None:
    """``module.load_state_dict`` of the tensors at ``path``, strictly, or one message naming the file."""
    try:
        module.load_state_dict(load_weights(path, what), strict=True)
    except RuntimeError as err:
        raise InputError(f"{path}: {what} do not match the saved config ({err})") from None


class PreTrainedPolicy(nn.Module, abc.ABC):
    """``config`` is the policy's configuration dataclass (a :class:`PolicyConfigBase`);
    ``config_class`` the dataclass a subclass is configured by."""

    config_class: ClassVar[type[PolicyConfigBase]]
    config: PolicyConfigBase

    @abc.abstractmethod
    def forward(self, inputs):
        """Actions (B, T, K, action_dim) for every token of a batch of episodes."""

    @abc.abstractmethod
    def start_episode(self, instruction_ids, instruction_mask=None):
        """Begin one episode; returns the state ``step`` advances."""

    @abc.abstractmethod
    def step(self, state, step_inputs):
        """One query of one episode (B = T = 1): the action chunk (K, action_dim); the caller
        executes its first ``config.open_loop_steps`` actions."""

    # -- what a subclass adds to save and load -----------------------------------------------------
    @property
    def backbone_identity(self) -> BackboneIdentity | None:
        """The frozen host the policy runs on (None: it has none)."""
        return None

    @abc.abstractmethod
    def _save_weights(self, directory: Path) -> None:
        """Write the trainable weights below ``directory``."""

    @abc.abstractmethod
    def _load_weights(self, directory: Path) -> None:
        """Read back what ``_save_weights`` wrote."""

    @classmethod
    def _from_config(cls, config: PolicyConfigBase, **host) -> "PreTrainedPolicy":
        """A fresh policy of ``config`` (``host``: what a hosted model is built on)."""
        return cls(config)

    # -- save and load -----------------------------------------------------------------------------
    def save_pretrained(self, directory, *, policy: str, rendering: dict | None = None) -> Path:
        """Write the policy folder: ``config.json`` (naming registry entry ``policy``, the host and
        the ``rendering`` of the training images, and the SHA-256 of each weight file) and the weights."""
        directory = Path(directory)
        directory.parent.mkdir(parents=True, exist_ok=True)
        with replacing_folder(directory) as fresh:  # built apart, then swapped in whole
            self._save_weights(fresh)
            SavedPolicyConfig(policy=policy, config=self.config, backbone=self.backbone_identity,
                              rendering=rendering, trainable_parameters=self.trainable_parameters(),
                              weights_sha256=weight_hashes(fresh)).write(fresh)
        return directory

    @classmethod
    def from_pretrained(cls, directory, **host) -> "PreTrainedPolicy":
        """The policy saved in ``directory``, rebuilt by its model class (its ``type``);
        ``host``: what a hosted model is rebuilt on (``backbone_cfg`` and/or a loaded ``backbone``).
        The saved config is at ``policy.saved``."""
        saved = SavedPolicyConfig.read(directory)
        if not isinstance(saved.config, cls.config_class):
            raise InputError(f"{Path(directory)}: a {saved.type!r} policy, not a {cls.config_class.type!r} one")
        policy = cls._from_config(saved.config, **host)
        policy._load_weights(Path(directory))
        saved.check_weights(directory)  # the weights saved with this config, not another policy's
        policy.saved = saved
        return policy

    @property
    def device(self):
        return next(self.parameters()).device

    def trainable_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)
