"""The policy types: one entry per model class a policy can be (torch-free).

A type is named by its configuration dataclass's ``type`` (``geocond``, ``state_mlp``). The
registry entries of :data:`geocond.policies.POLICIES` name their type (``PolicySpec.type``), a saved
policy's ``config.json`` stores it (:mod:`geocond.model.saved_policy`), and
:mod:`geocond.model.factory` builds its model class, so all three read this one table.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from geocond.model.configuration_base import PolicyConfigBase
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.configuration_state_mlp import StateMLPConfig


@dataclass(frozen=True)
class PolicyType:
    """``config_class``: the type's configuration dataclass; ``model_class_path``: ``module:Class``
    of its model (a torch module, imported when a model is built); ``uses_host``: whether it runs
    on the frozen Qwen3.5 host and reads the host's tokenizer."""

    config_class: type[PolicyConfigBase]
    model_class_path: str
    uses_host: bool

    @property
    def name(self) -> str:
        return self.config_class.type

    def model_class(self):
        module, _, name = self.model_class_path.partition(":")
        return getattr(importlib.import_module(module), name)


POLICY_TYPES: dict[str, PolicyType] = {t.name: t for t in (
    PolicyType(GeocondConfig, "geocond.model.modeling_geocond:GeocondPolicy", uses_host=True),
    PolicyType(StateMLPConfig, "geocond.model.modeling_state_mlp:StateMLPPolicy", uses_host=False),
)}
