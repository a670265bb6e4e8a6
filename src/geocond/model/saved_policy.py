"""What a saved policy folder says it is: one ``config.json``, read and written here (torch-free).

A folder written by ``save_pretrained`` (:class:`geocond.model.pretrained.PreTrainedPolicy`)::

    config.json          {"type", "policy", "config", "backbone", "rendering", "trainable_parameters"}
    model.safetensors    the trainable tensors outside LoRA
    lora/                peft's adapter (adapter_config.json, adapter_model.safetensors), host policies only

``type`` names the model class (:data:`POLICY_CONFIGS`: ``geocond`` or ``state_mlp``), ``policy``
the registry entry (:data:`geocond.policies.POLICIES`), ``config`` every field of the model's
configuration dataclass, ``backbone`` the host it was trained on (:class:`BackboneIdentity`; null for
a model without a host), ``rendering`` the render settings of the images it was trained on (null
for a policy without cameras), which every evaluation must match.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geocond.errors import InputError
from geocond.inputs import INPUTS
from geocond.model.configuration import PolicyConfigBase
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.configuration_state_mlp import StateMLPConfig
from geocond.policies import PolicySpec, get_policy
from geocond.serialization import dataclass_from_dict, dataclass_to_dict, read_json_file

SAVED_CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"

# config.json "type" -> the configuration dataclass of that model
POLICY_CONFIGS: dict[str, type[PolicyConfigBase]] = {c.type: c for c in (GeocondConfig, StateMLPConfig)}
# PolicySpec.model -> the configuration dataclass of that model
MODEL_CONFIGS: dict[str, type[PolicyConfigBase]] = {"host": GeocondConfig, "mlp": StateMLPConfig}


@dataclass(frozen=True)
class BackboneIdentity:
    """The frozen host a policy's LoRA belongs to: the backbone settings that change its weights
    (``seed`` only for a shipped architecture's random weights; None for a checkpoint folder),
    and ``files_sha256``, a hash of what defines it on disk (a checkpoint folder's ``config.json``
    and weights index; a shipped architecture's JSON config)."""

    source: str
    seed: int | None
    dtype: str
    files_sha256: str


def policy_config(spec: PolicySpec, seed: int, values: dict[str, Any], data_widths: dict[str, int]) -> PolicyConfigBase:
    """The configuration of a fresh policy of registry entry ``spec``. ``values``: fields from the
    settings' ``policy`` section; ``data_widths``: ``proprio_dim``/``vision_dim`` of the training
    data (defaults only, for policies that see the scene)."""
    kind = INPUTS[spec.inputs]
    values = {**values, "condition": spec.condition, "seed": int(seed)}
    if kind.needs_vision:
        for key, width in data_widths.items():
            values.setdefault(key, width)
    else:
        values["proprio_dim"] = kind.width
        if spec.model == "host":
            values["num_cameras"] = 0  # the host without cameras: a (B, T, 0) vision input
    cls = MODEL_CONFIGS[spec.model]
    return dataclass_from_dict(cls, values, f"policy {spec.name}: {cls.what}")


@dataclass
class SavedPolicyConfig:
    """The contents of a saved policy's ``config.json`` (module docstring)."""

    policy: str
    config: PolicyConfigBase
    backbone: BackboneIdentity | None
    rendering: dict | None
    trainable_parameters: int

    @property
    def type(self) -> str:
        return self.config.type

    @property
    def spec(self) -> PolicySpec:
        return get_policy(self.policy)

    def to_json(self) -> dict[str, Any]:
        return {"type": self.type, "policy": self.policy, "config": self.config.to_dict(),
                "backbone": None if self.backbone is None else dataclass_to_dict(self.backbone),
                "rendering": self.rendering, "trainable_parameters": int(self.trainable_parameters)}

    def write(self, directory) -> Path:
        from geocond.files import write_text  # the one way to write a file (never through a link)

        path = Path(directory) / SAVED_CONFIG_FILE
        return write_text(path, json.dumps(self.to_json(), indent=1, sort_keys=True) + "\n")

    @classmethod
    def read(cls, directory) -> "SavedPolicyConfig":
        """Read and check ``directory/config.json``; every problem names the file and the field."""
        path = Path(directory) / SAVED_CONFIG_FILE
        if not path.is_file():
            raise InputError(f"{path}: missing (expected a policy folder saved by geocond train)")
        meta = read_json_file(path, "a saved policy's config")
        if not isinstance(meta, dict):
            raise InputError(f"{path}: expected a JSON object")
        missing = [k for k in ("type", "policy", "config", "backbone", "rendering", "trainable_parameters")
                   if k not in meta]
        if missing:
            raise InputError(f"{path}: missing field(s) {missing} (a policy saved before this format: retrain it)")
        if meta["type"] not in POLICY_CONFIGS:
            raise InputError(f"{path}: field 'type' is {meta['type']!r}; expected one of {sorted(POLICY_CONFIGS)}")
        try:
            spec = get_policy(meta["policy"])
        except (InputError, TypeError) as err:
            raise InputError(f"{path}: field 'policy': {err}") from None
        if POLICY_CONFIGS[meta["type"]] is not MODEL_CONFIGS[spec.model]:
            raise InputError(f"{path}: field 'type' is {meta['type']!r}, but policy {spec.name!r} is a "
                             f"{MODEL_CONFIGS[spec.model].type!r} model")
        config = POLICY_CONFIGS[meta["type"]].from_dict(meta["config"], f"{path}: field 'config'")
        backbone = meta["backbone"]
        if backbone is not None:
            backbone = dataclass_from_dict(BackboneIdentity, backbone, f"{path}: field 'backbone'")
        rendering = meta["rendering"]
        if rendering is not None and not isinstance(rendering, dict):
            raise InputError(f"{path}: field 'rendering' must be an object or null")
        width = INPUTS[spec.inputs].width
        if width is not None and int(config.proprio_dim) != width:
            raise InputError(f"{path}: field 'config.proprio_dim' is {config.proprio_dim}; expected {spec.name}'s "
                             f"state width {width}")
        return cls(policy=spec.name, config=config, backbone=backbone, rendering=rendering,
                   trainable_parameters=meta["trainable_parameters"])
