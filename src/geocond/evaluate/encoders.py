"""The rollout's input encoders: a policy's torch inputs at each query of a live episode.

They compute what :mod:`geocond.inputs` computes for training, by the same functions: the state
vectors of :data:`geocond.inputs.INPUTS` and the feature families of
:class:`geocond.features.OnlineFeatures`, at the policy's frames. At test time the gate's input can
be knocked out (:data:`geocond.experiments.KNOCKOUT_MODES`): ``zero`` feeds zeros; ``shuffle``
feeds the gate features of a query s drawn uniformly from the episode's queries so far, 0, n, ...,
t (the values are the episode's own, the timing is destroyed).
"""

from __future__ import annotations

import numpy as np
import torch

from geocond.contracts import PolicyInputs
from geocond.errors import InputError
from geocond.experiments import KNOCKOUT_MODES
from geocond.features import OnlineFeatures
from geocond.geometry import PROPRIO, QuatSigns
from geocond.inputs import INPUTS, InputKind


class SceneInputEncoder:
    """Per-step ``scene`` inputs of one condition's policy, one episode at a time; ``interval``:
    the policy's ``open_loop_steps``, the control steps between its queries."""

    def __init__(self, condition, num_cameras: int, vision_encoder, interval: int = 1):
        self.condition = condition  # geocond.conditions.Condition
        self.num_cameras = int(num_cameras)
        self.vision = vision_encoder
        self.features = OnlineFeatures(interval=interval)
        self.knockout: str | None = None
        self._rng: np.random.Generator | None = None
        self._gate_history: list[np.ndarray] = []

    def start(self, knockout: str | None, rng: np.random.Generator | None) -> None:
        if knockout is not None and knockout not in KNOCKOUT_MODES:
            raise InputError(f"knockout: {knockout!r}; expected one of {KNOCKOUT_MODES}")
        if knockout is not None and not self.condition.uses_gate:
            raise InputError(f"knockout: condition {self.condition.name!r} has no gate adapter to knock out")
        self.features.reset()
        self.knockout, self._rng, self._gate_history = knockout, rng, []

    def _gate_input(self, g: np.ndarray) -> np.ndarray:
        self._gate_history.append(g)
        if self.knockout == "zero":
            return np.zeros_like(g)
        if self.knockout == "shuffle":
            return self._gate_history[int(self._rng.integers(len(self._gate_history)))]
        return g

    def observe(self, obs, prev_action: np.ndarray) -> None:
        """Advance by one control frame the policy does not query: the frame joins the window of
        the next query's features (:class:`geocond.features.OnlineFeatures`)."""
        self.features.append(obs.poses(), float(prev_action[-1]), True)

    def _features(self, obs, prev_action: np.ndarray) -> dict:
        """The feature families at a query frame (appends it first), the gate's knocked out."""
        feats = self.features.update(obs.poses(), float(prev_action[-1]), True)
        gate_family = self.condition.gate_features
        if gate_family is not None:
            feats[gate_family] = self._gate_input(feats[gate_family])
        return feats

    def __call__(self, obs, prev_action: np.ndarray):
        """The policy's inputs at a query frame."""
        feats = self._features(obs, prev_action)
        if self.num_cameras:
            # Both cameras in one vision-tower call: agent-view then wrist, as in training.
            vision = self.vision.encode(np.stack([obs.images["agentview"], obs.images["wrist"]])).reshape(1, -1)
        else:
            vision = torch.zeros(1, 0)
        return PolicyInputs(
            instruction_ids=None,
            vision=vision.view(1, 1, -1),
            proprio=_row(obs.proprio),
            prev_action=_row(prev_action),
            features={fam: _row(feats[fam]) for fam in self.condition.feature_families},
        )


class StateInputEncoder:
    """Per-step inputs of a state-only kind, one episode at a time (quaternion signs carried)."""

    def __init__(self, kind: InputKind):
        self.kind = kind
        self.signs = QuatSigns()

    def start(self, knockout: str | None, rng: np.random.Generator | None) -> None:
        if knockout is not None:
            raise InputError(f"knockout: {self.kind.name!r} inputs have no gate adapter to knock out")
        self.signs.reset()

    def state(self, obs) -> np.ndarray:
        """The (width,) state of ``obs`` (advances the quaternion-sign memory)."""
        grip = np.asarray(obs.proprio)[None, PROPRIO.gripper]
        return self.kind.state_vector(obs.poses()[None], grip, self.signs)[0]

    def observe(self, obs, prev_action: np.ndarray) -> np.ndarray:
        """Advance by one control frame without querying the policy (keeps the signs continuous)."""
        return self.state(obs)

    def __call__(self, obs, prev_action: np.ndarray):
        return PolicyInputs(instruction_ids=None, vision=torch.zeros(1, 1, 0), proprio=_row(self.observe(obs, prev_action)),
                            prev_action=_row(prev_action))


def _row(x):
    return torch.as_tensor(np.asarray(x, dtype=np.float32)).view(1, 1, -1)


def input_encoder(spec, policy, vision_encoder=None):
    """The rollout-side encoder of ``spec``'s inputs for a loaded ``policy``."""
    kind = INPUTS[spec.inputs]
    if kind.needs_vision:
        return SceneInputEncoder(policy.config.condition_spec, policy.config.num_cameras, vision_encoder,
                                 interval=policy.config.open_loop_steps)
    return StateInputEncoder(kind)
