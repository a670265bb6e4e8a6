"""Every policy the study trains: one registry entry each (no torch at import).

A :class:`PolicySpec` says what a policy reads (:data:`geocond.inputs.INPUTS`), the frame its
actions live in (:data:`geocond.actions.ACTION_FRAMES`), its policy type
(:data:`geocond.model.policy_types.POLICY_TYPES`: ``geocond``, the frozen Qwen3.5 host with LoRA;
``state_mlp``, the frame diagnostic's MLP) and the condition whose features it consumes. There is
one entry per condition of
:data:`geocond.conditions.CONDITIONS` (the main study) and one per state-only policy of the frame
diagnostic (Sec. 3.3):

``state-abs``      the host (c0, no cameras) on the absolute world-frame state; world-frame actions.
``state-rel``      the host on the relative state; EE-frame actions. Invariant under a relabeling G
                   (a rotation R_z about a vertical axis): its inputs are unchanged
                   (``(G T_ee)^-1 (G T_obj) = T_ee^-1 T_obj``); its EE-frame action
                   ``a_ee = (R_ee^T dp, R_ee^T dw, grip)`` is converted with the orientation it
                   observes, ``R_ee' = R_z R_ee``, and the rollout maps it back with ``R_z^T``:
                   ``R_z^T R_z R_ee a_ee = R_ee a_ee``, the same physical action; its previous
                   action is fed back in the EE frame too.
``state-abs-mlp``  an MLP on the absolute state and the previous action: the capacity control.

All of them implement :class:`geocond.model.pretrained.PreTrainedPolicy`; :mod:`geocond.model.factory`
builds, saves and loads them, and a saved policy's ``config.json`` names its entry
(:mod:`geocond.model.saved_policy`). This module holds the names and specs only.
"""

from __future__ import annotations

from dataclasses import dataclass

from geocond.conditions import CONDITIONS
from geocond.errors import InputError
from geocond.inputs import INPUTS


@dataclass(frozen=True)
class PolicySpec:
    name: str
    description: str
    inputs: str  # key of geocond.inputs.INPUTS
    action_frame: str  # key of geocond.actions.ACTION_FRAMES
    type: str  # key of geocond.model.policy_types.POLICY_TYPES
    condition: str  # the condition whose feature families the policy consumes

    @property
    def state_only(self) -> bool:
        """A policy of the frame diagnostic: no cameras, trained on one task's state."""
        return not INPUTS[self.inputs].needs_vision


POLICIES: dict[str, PolicySpec] = {
    **{c.name: PolicySpec(c.name, f"{c.role}: {c.content}", "scene", "world", "geocond", c.name)
       for c in CONDITIONS.values()},
    **{s.name: s for s in (
        PolicySpec("state-abs", "host (c0) on absolute world-frame state; world-frame actions",
                   "absolute", "world", "geocond", "c0"),
        PolicySpec("state-rel", "host (c0) on 14-d relative geometry + gripper; EE-frame actions",
                   "relative", "ee", "geocond", "c0"),
        PolicySpec("state-abs-mlp", "MLP on absolute state + previous action; world-frame actions",
                   "absolute", "world", "state_mlp", "c0"),
    )},
}
STATE_POLICIES: tuple[str, ...] = tuple(n for n, s in POLICIES.items() if s.state_only)


def get_policy(name: str) -> PolicySpec:
    try:
        return POLICIES[name]
    except KeyError:
        raise InputError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}") from None
