"""What a saved policy folder says it is: one ``config.json``, read and written here (torch-free).

A folder written by ``save_pretrained`` (:class:`geocond.model.pretrained.PreTrainedPolicy`)::

    config.json          {"type", "policy", "config", "backbone", "rendering", "trainable_parameters",
                          "weights_sha256"}
    model.safetensors    the trainable tensors outside LoRA
    lora/                peft's adapter (adapter_config.json, adapter_model.safetensors), host policies only

``type`` names the policy type (:data:`geocond.model.policy_types.POLICY_TYPES`: ``geocond`` or
``state_mlp``), ``policy`` the registry entry (:data:`geocond.policies.POLICIES`), ``config`` every
field of the model's configuration dataclass, ``backbone`` the host it was trained on
(:class:`BackboneIdentity`; null for a model without a host), ``rendering`` the render settings of the images it was trained on (null
for a policy without cameras), which every evaluation must match, and ``weights_sha256`` the SHA-256
of each weight file of the folder (every ``*.safetensors`` below it, by its path relative to the
folder), which binds the weights to this config: a folder whose weights are not the ones saved with
it, or hold a file it does not record, is refused when loaded (:meth:`SavedPolicyConfig.check_weights`).
The ``policy`` label must name an entry whose condition is ``config.condition``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geocond.errors import InputError
from geocond.hashing import sha256_file
from geocond.inputs import INPUTS
from geocond.model.configuration_base import PolicyConfigBase
from geocond.model.policy_types import POLICY_TYPES
from geocond.policies import PolicySpec, get_policy
from geocond.serialization import dataclass_from_dict, dataclass_to_dict, read_json_file

SAVED_CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
WEIGHT_FILES = "*.safetensors"  # every weight file of a saved policy, at any depth (peft's lora/ too)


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
        if POLICY_TYPES[spec.type].uses_host:
            values["num_cameras"] = 0  # the host without cameras: a (B, T, 0) vision input
    cls = POLICY_TYPES[spec.type].config_class
    return dataclass_from_dict(cls, values, f"policy {spec.name}: {cls.what}")


@dataclass
class SavedPolicyConfig:
    """The contents of a saved policy's ``config.json`` (module docstring)."""

    policy: str
    config: PolicyConfigBase
    backbone: BackboneIdentity | None
    rendering: dict | None
    trainable_parameters: int
    weights_sha256: dict[str, str]  # weight file (relative to the folder) -> SHA-256, at save time

    @property
    def type(self) -> str:
        return self.config.type

    @property
    def spec(self) -> PolicySpec:
        return get_policy(self.policy)

    def to_json(self) -> dict[str, Any]:
        return {"type": self.type, "policy": self.policy, "config": self.config.to_dict(),
                "backbone": None if self.backbone is None else dataclass_to_dict(self.backbone),
                "rendering": self.rendering, "trainable_parameters": int(self.trainable_parameters),
                "weights_sha256": dict(sorted(self.weights_sha256.items()))}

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
        missing = [k for k in ("type", "policy", "config", "backbone", "rendering", "trainable_parameters",
                               "weights_sha256") if k not in meta]
        if missing:
            raise InputError(f"{path}: missing field(s) {missing} (a policy saved before this format: retrain it)")
        if meta["type"] not in POLICY_TYPES:
            raise InputError(f"{path}: field 'type' is {meta['type']!r}; expected one of {sorted(POLICY_TYPES)}")
        try:
            spec = get_policy(meta["policy"])
        except (InputError, TypeError) as err:
            raise InputError(f"{path}: field 'policy': {err}") from None
        if meta["type"] != spec.type:
            raise InputError(f"{path}: field 'type' is {meta['type']!r}, but policy {spec.name!r} is a "
                             f"{spec.type!r} model")
        config = POLICY_TYPES[meta["type"]].config_class.from_dict(meta["config"], f"{path}: field 'config'")
        if config.condition != spec.condition:
            raise InputError(f"{path}: field 'policy' is {spec.name!r} (condition {spec.condition!r}) but field "
                             f"'config.condition' is {config.condition!r}; expected the label of the policy this "
                             "config describes (a folder relabelled or copied from another policy: retrain it)")
        hashes = meta["weights_sha256"]
        if not isinstance(hashes, dict) or not all(isinstance(k, str) and _is_sha256(v) for k, v in hashes.items()):
            raise InputError(f"{path}: field 'weights_sha256' must be an object of weight file -> SHA-256 "
                             f"(64 hex digits), got {json.dumps(hashes)[:200]}")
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
                   trainable_parameters=meta["trainable_parameters"], weights_sha256=dict(hashes))

    def check_weights(self, directory) -> None:
        """The folder's weight files are those :func:`weight_hashes` found when it was saved: none
        missing, none added, each with its recorded SHA-256; otherwise an InputError naming the file
        (and both hashes)."""
        directory = Path(directory)
        config_file, found = directory / SAVED_CONFIG_FILE, weight_hashes(directory)
        retrain = "retrain the policy, or put its own weights back"
        for name in sorted(set(found) - set(self.weights_sha256)):
            raise InputError(f"{directory / name}: a weight file that {config_file} does not record (field "
                             f"'weights_sha256' lists {sorted(self.weights_sha256)}); remove it or {retrain}")
        for name in sorted(set(self.weights_sha256) - set(found)):
            raise InputError(f"{directory / name}: missing, but {config_file} records its sha256 "
                             f"{self.weights_sha256[name]}; the policy folder is incomplete: {retrain}")
        for name, recorded in sorted(self.weights_sha256.items()):
            if found[name] != recorded:
                raise InputError(f"{directory / name}: sha256 {found[name]}, but {config_file} records {recorded} "
                                 f"(field 'weights_sha256'): not the weights saved with this config; {retrain}")


def weight_hashes(directory) -> dict[str, str]:
    """The SHA-256 of every weight file below ``directory`` (:data:`WEIGHT_FILES`), by its path
    relative to it: what a saved policy's ``config.json`` records."""
    directory = Path(directory)
    return {p.relative_to(directory).as_posix(): sha256_file(p)
            for p in sorted(directory.rglob(WEIGHT_FILES)) if p.is_file()}


def _is_sha256(value) -> bool:
    return isinstance(value, str) and len(value) == 64 and all(c in "0123456789abcdef" for c in value)
