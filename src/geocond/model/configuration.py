"""What every policy's configuration shares, and the frozen host's: torch-free dataclasses.

As LeRobot splits ``configuration_<name>.py`` from ``modeling_<name>.py``, each policy model has a
configuration module of its own (:mod:`geocond.model.configuration_geocond`,
:mod:`geocond.model.configuration_state_mlp`) whose dataclass extends :class:`PolicyConfigBase`.
They import neither torch nor the simulator, so the workflow's start-up checks build them to
check a config (:mod:`geocond.workflow_config`) by the very rules a training job applies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from geocond.actions import ACTION_DIM, CHUNK, open_loop_problem
from geocond.conditions import Condition, get_condition
from geocond.errors import InputError
from geocond.serialization import Bound, check_bounds, dataclass_from_dict, dataclass_to_dict

# Shipped architecture names -> JSON file in geocond/model/hosts/ (random-weight hosts).
ARCHITECTURES: dict[str, str] = {
    "tiny": "qwen3.5-tiny.json",
    "qwen3.5-tiny": "qwen3.5-tiny.json",
    "qwen3.5-0.8b": "qwen3.5-0.8b.json",
}
# The shipped hosts' files (architecture JSONs, the tiny host's tokenizer), inside the package.
HOSTS_DIR = ("model", "hosts")
DTYPE_NAMES = ("bfloat16", "float16", "float32")


@dataclass
class BackboneConfig:
    """Where the frozen host comes from and how it is instantiated.

    source: shipped architecture name (random init), checkpoint folder, or cached HF repo id.
    seed: random-init seed for shipped architectures (ignored for checkpoints).
    dtype: "float32" | "bfloat16" | "float16" for the frozen weights.
    attn_implementation: "sdpa" | "eager" (full-attention layers).
    """

    source: str = "tiny"
    seed: int = 0
    dtype: str = "float32"
    attn_implementation: str = "sdpa"

    # The range of each whole-number field and why (workflow/schemas/config.schema.yaml states the same).
    bounds: ClassVar[dict[str, Bound]] = {"seed": Bound(0, None, "a seed: the study's seeds are whole numbers >= 0")}

    def __post_init__(self) -> None:
        check_bounds(self, self.bounds, "backbone config")
        if self.dtype not in DTYPE_NAMES:
            raise InputError(f"backbone config: field 'dtype' is {self.dtype!r}; expected one of {sorted(DTYPE_NAMES)}")
        if self.attn_implementation not in ("sdpa", "eager"):
            raise InputError(
                f"backbone config: field 'attn_implementation' is {self.attn_implementation!r}; expected 'sdpa' or 'eager'"
            )

    @property
    def is_architecture(self) -> bool:
        return self.source in ARCHITECTURES


@dataclass
class PolicyConfigBase:
    """The fields every policy has (saved in its ``config.json``).

    condition: the registry condition whose feature families the policy consumes (c0: none).
    chunk: actions predicted per query (K). action_dim: 7 (OSC_POSE delta + gripper).
    open_loop_steps: actions of each predicted chunk executed before the policy sees the next
        observation (1..chunk). 1: receding horizon, a token per control step; ``chunk`` (the
        default, None): the whole chunk, as openvla-oft executes it on LIBERO and every profile does. The policy's tokens are the frames it
        is queried at, in training (every phase of each demonstration) and in rollouts alike.
    proprio_dim: width P of the proprio input (B, T, P).
    prev_action_steps: how many previous actions a token sees; the ``prev_action`` input is
        (B, T, prev_action_steps * action_dim), most recent last. 1 = the last executed action.
    seed: init seed of all trainable modules.
    """

    type: ClassVar[str]  # the saved config's "type", which names the model class
    what: ClassVar[str]  # how messages name this config

    condition: str = "c0"
    chunk: int = CHUNK
    open_loop_steps: int | None = None  # None: chunk
    action_dim: int = ACTION_DIM
    proprio_dim: int = 8
    prev_action_steps: int = 1
    seed: int = 0

    # fields that must be >= 1 / >= 0; subclasses extend them
    positive_fields: ClassVar[tuple[str, ...]] = ("chunk", "action_dim")
    non_negative_fields: ClassVar[tuple[str, ...]] = ("proprio_dim", "prev_action_steps")
    bounds: ClassVar[dict[str, Bound]] = {"seed": Bound(0, None, "a seed: the study's seeds are whole numbers >= 0")}

    def __post_init__(self) -> None:
        if self.open_loop_steps is None:
            self.open_loop_steps = self.chunk
        try:
            get_condition(self.condition)
        except InputError as err:
            raise InputError(f"{self.what}: field 'condition': {err.args[0]}") from None
        check_bounds(self, self.bounds, self.what)
        for bound, names in ((1, self.positive_fields), (0, self.non_negative_fields)):
            for name in names:
                if int(getattr(self, name)) < bound:
                    raise InputError(f"{self.what}: field {name!r} must be >= {bound}; got {getattr(self, name)}")
        if (why := open_loop_problem(self.chunk, self.open_loop_steps)) is not None:
            raise InputError(f"{self.what}: field 'open_loop_steps': {why}")

    @property
    def condition_spec(self) -> Condition:
        """The registry entry of ``condition`` (what it feeds where)."""
        return get_condition(self.condition)

    @property
    def prev_action_dim(self) -> int:
        return self.prev_action_steps * self.action_dim

    def to_dict(self) -> dict[str, Any]:
        return dataclass_to_dict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any], where: str | None = None):
        return dataclass_from_dict(cls, values, where or cls.what)
