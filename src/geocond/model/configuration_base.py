"""What every policy's configuration shares (:class:`PolicyConfigBase`): a torch-free dataclass.

As LeRobot splits ``configuration_<name>.py`` from ``modeling_<name>.py``, each policy type
(:data:`geocond.model.policy_types.POLICY_TYPES`) has a configuration module of its own
(:mod:`geocond.model.configuration_geocond`, :mod:`geocond.model.configuration_state_mlp`) whose
dataclass extends :class:`PolicyConfigBase`. They import neither torch nor the simulator, so the
workflow's start-up checks build them to check a config (:mod:`geocond.workflow_config`) by the
very rules a training job applies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from geocond.actions import ACTION_DIM, CHUNK, open_loop_problem
from geocond.conditions import Condition, get_condition
from geocond.errors import InputError
from geocond.serialization import Bound, check_bounds, dataclass_from_dict, dataclass_to_dict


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
