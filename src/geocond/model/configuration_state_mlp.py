"""``state-abs-mlp``'s configuration (:class:`geocond.model.modeling_state_mlp.StateMLPPolicy`): torch-free."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from geocond.model.configuration_base import PolicyConfigBase


@dataclass
class StateMLPConfig(PolicyConfigBase):
    """Sec. 3.3's capacity control, beyond :class:`PolicyConfigBase`: ``hidden`` units in each of
    ``layers`` hidden layers (GELU)."""

    type: ClassVar[str] = "state_mlp"
    what: ClassVar[str] = "state MLP config"
    positive_fields: ClassVar[tuple[str, ...]] = ("chunk", "action_dim", "proprio_dim", "hidden", "layers")
    non_negative_fields: ClassVar[tuple[str, ...]] = ("prev_action_steps",)

    proprio_dim: int = 22
    hidden: int = 256
    layers: int = 2
