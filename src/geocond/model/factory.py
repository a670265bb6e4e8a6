"""Build, save and load the study's policies: the registry entries (:data:`geocond.policies.POLICIES`)
made into models (cf. LeRobot's ``policies/factory.py``).

:func:`build_policy` is the one way a model is made from its configuration (the model class of its
``type``, :data:`geocond.model.policy_types.POLICY_TYPES`); :func:`create_policy` makes a fresh
policy of a registry entry with what running it needs (:class:`LoadedPolicy`); :func:`save_policy`
and :func:`load_policy` write and read the folder of :mod:`geocond.model.saved_policy`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from geocond.errors import InputError
from geocond.model.backbone import Backbone, load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_base import PolicyConfigBase
from geocond.model.modeling_state_mlp import mlp_tokenizer
from geocond.model.policy_types import POLICY_TYPES
from geocond.model.pretrained import PreTrainedPolicy
from geocond.model.saved_policy import SAVED_CONFIG_FILE, BackboneIdentity, SavedPolicyConfig, policy_config
from geocond.model.tokenizer import load_tokenizer
from geocond.policies import PolicySpec
from geocond.serialization import dataclass_to_dict


@dataclass
class LoadedPolicy:
    """A policy with what rolling it out needs: its entry, tokenizer and (host) backbone."""

    spec: PolicySpec
    model: PreTrainedPolicy
    tokenizer: Any
    backbone: Backbone | None = None
    rendering: dict | None = None  # render settings of the training images (policies that see them)


def build_policy(config: PolicyConfigBase, backbone_cfg: BackboneConfig | None = None, meta: bool = False,
                 backbone: Backbone | None = None) -> PreTrainedPolicy:
    """A fresh model of ``config``, on the frozen host ``backbone_cfg`` describes (or on a loaded
    ``backbone``) when its model has one. ``meta=True``: no weights (parameter accounting only)."""
    policy_type = POLICY_TYPES[config.type]
    cls = policy_type.model_class()
    if meta:
        host = load_backbone(backbone_cfg, meta=True) if policy_type.uses_host else None
        with torch.device("meta"):
            return cls._from_config(config, backbone=host)
    return cls._from_config(config, backbone_cfg=backbone_cfg, backbone=backbone)


def _runtime(spec: PolicySpec, model: PreTrainedPolicy, backbone: Backbone | None, rendering=None) -> LoadedPolicy:
    tokenizer = load_tokenizer(backbone) if backbone is not None else mlp_tokenizer()
    return LoadedPolicy(spec, model, tokenizer, backbone, rendering)


def create_policy(spec: PolicySpec, backbone_cfg: BackboneConfig, seed: int, values: dict[str, Any],
                  data_widths: dict[str, int]) -> LoadedPolicy:
    """A fresh policy of registry entry ``spec`` (:func:`geocond.model.saved_policy.policy_config`)."""
    config = policy_config(spec, seed, values, data_widths)
    backbone = load_backbone(backbone_cfg) if POLICY_TYPES[config.type].uses_host else None
    return _runtime(spec, build_policy(config, backbone=backbone), backbone)


def save_policy(loaded: LoadedPolicy, directory) -> Path:
    """The policy folder: weights and one ``config.json`` naming its entry, host and rendering."""
    return loaded.model.save_pretrained(directory, policy=loaded.spec.name, rendering=loaded.rendering)


def host_differences(trained: BackboneIdentity | None, here: BackboneIdentity) -> list[str]:
    """``backbone.<field>: <trained> in training vs <here> here`` for every field of the host's
    identity that differs (a saved policy without a recorded host differs in all of them). Two
    checkpoint folders (no seed) are the same host when their files are, wherever they lie."""
    if trained is None:
        return [f"backbone: none recorded in training vs {dataclass_to_dict(here)} here"]
    a, b = dataclass_to_dict(trained), dataclass_to_dict(here)
    same_anywhere = a["seed"] is None and b["seed"] is None
    return [f"backbone.{k}: {a[k]!r} in training vs {b[k]!r} here" for k in a
            if a[k] != b[k] and not (k == "source" and same_anywhere)]


def load_policy(directory, backbone_cfg: BackboneConfig) -> LoadedPolicy:
    """Reload a policy saved by :func:`save_policy`; a host policy on the host ``backbone_cfg``
    describes, which must be the host it was trained on (its ``config.json`` names it)."""
    config_file = Path(directory) / SAVED_CONFIG_FILE
    saved = SavedPolicyConfig.read(directory)
    if not saved.spec.state_only and saved.rendering is None:
        raise InputError(f"{config_file}: field 'rendering' is null, but policy "
                         f"{saved.policy!r} sees the cameras (the render settings of its training images; retrain it)")
    policy_type = POLICY_TYPES[saved.type]
    backbone = load_backbone(backbone_cfg) if policy_type.uses_host else None
    if backbone is not None and (differences := host_differences(saved.backbone, backbone.identity)):
        raise InputError(f"{config_file}: policy {saved.policy!r} was trained on another host than this "
                         f"evaluation's ({'; '.join(differences)}); evaluate it with the backbone settings it "
                         "was trained with, or retrain it on this host")
    return _runtime(saved.spec, policy_type.model_class().from_pretrained(directory, backbone=backbone), backbone, saved.rendering)
