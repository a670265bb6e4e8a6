"""The geocond policy's configuration (:class:`geocond.model.modeling_geocond.GeocondPolicy`): torch-free."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from geocond.errors import InputError
from geocond.model.configuration_base import PolicyConfigBase

# LoRA targets (module-name suffixes inside the text model). q/k/v/o: the 6 full-attention layers;
# in_proj_qkv + in_proj_z: the GDN layers' QKV projection (Qwen3-Next's fused ``in_proj_qkvz``,
# split in Qwen3.5). See ``geocond.model.params`` for why this list reproduces the paper's count.
DEFAULT_LORA_TARGETS: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj", "in_proj_qkv", "in_proj_z")

# GDN decay-path projections/parameters: never adapted, so decay conditioning exists only via Eq. 1.
FORBIDDEN_LORA_TARGETS: frozenset[str] = frozenset({"in_proj_a", "in_proj_b", "A_log", "dt_bias"})


@dataclass
class GeocondConfig(PolicyConfigBase):
    """Everything that defines a geocond policy's trainable part, beyond :class:`PolicyConfigBase`.

    vision_dim: pooled width of one camera (None: the host's vision hidden size, 768 for 0.8B).
    num_cameras: cameras concatenated in the ``vision`` input (agent-view, wrist); 0 for the
        state-only policies of the frame diagnostic (a (B, T, 0) vision input).
    vision_scale: factor on the vision features before the input projection (Sec. 2: 0.22).
    lora_rank / lora_alpha / lora_dropout / lora_targets: peft LoRA on the text model only.
    head_hidden: units of the action head's hidden layer. input_proj_bias: bias of the input projection.
    gate_init_std: std of W in Eq. 1.
    """

    type: ClassVar[str] = "geocond"
    what: ClassVar[str] = "policy config"
    positive_fields: ClassVar[tuple[str, ...]] = ("chunk", "action_dim", "lora_rank", "head_hidden")
    non_negative_fields: ClassVar[tuple[str, ...]] = ("num_cameras", "proprio_dim", "prev_action_steps")

    vision_dim: int | None = None
    num_cameras: int = 2
    vision_scale: float = 0.22
    lora_rank: int = 16
    lora_alpha: float = 32.0
    lora_dropout: float = 0.0
    lora_targets: tuple[str, ...] = DEFAULT_LORA_TARGETS
    head_hidden: int = 512
    input_proj_bias: bool = True
    gate_init_std: float = 0.02

    def __post_init__(self) -> None:
        self.lora_targets = tuple(self.lora_targets)
        bad = sorted(set(self.lora_targets) & FORBIDDEN_LORA_TARGETS)
        if bad:
            raise InputError(
                f"{self.what}: field 'lora_targets' includes GDN decay projections {bad}; these are never "
                "adapted (decay-gate conditioning must exist only through the gate adapter)"
            )
        super().__post_init__()
