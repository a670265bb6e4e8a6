"""Every policy the study trains: one registry entry each (no torch at import).

A :class:`PolicySpec` says what a policy reads (:data:`geocond.inputs.INPUTS`), the frame its
actions live in (:data:`geocond.actions.ACTION_FRAMES`), its model (``host``: the frozen Qwen3.5 with
LoRA, :class:`geocond.model.policy.GeocondPolicy`; ``mlp``: :class:`geocond.model.state_mlp.StateMLPPolicy`)
and the condition whose features it consumes. There is one entry per condition of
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

All of them implement :class:`geocond.model.interface.PreTrainedPolicy`. A saved policy folder is
the model's own ``save_pretrained`` files; a state-only policy's folder also holds
``state_policy.json``, naming its entry (a condition's is named by its ``policy_config.json``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geocond.conditions import CONDITIONS
from geocond.errors import InputError

MARKER_FILE = "state_policy.json"
MARKER_FORMAT = "geocond-state-policy/1"


@dataclass(frozen=True)
class PolicySpec:
    name: str
    description: str
    inputs: str  # key of geocond.inputs.INPUTS
    action_frame: str  # key of geocond.actions.ACTION_FRAMES
    model: str  # "host" | "mlp"
    condition: str  # the condition whose feature families the policy consumes

    @property
    def state_only(self) -> bool:
        """A policy of the frame diagnostic: no cameras, trained on one task's state."""
        from geocond.inputs import INPUTS

        return not INPUTS[self.inputs].needs_vision


POLICIES: dict[str, PolicySpec] = {
    **{c.name: PolicySpec(c.name, f"{c.role}: {c.content}", "scene", "world", "host", c.name)
       for c in CONDITIONS.values()},
    **{s.name: s for s in (
        PolicySpec("state-abs", "host (c0) on absolute world-frame state; world-frame actions",
                   "absolute", "world", "host", "c0"),
        PolicySpec("state-rel", "host (c0) on 14-d relative geometry + gripper; EE-frame actions",
                   "relative", "ee", "host", "c0"),
        PolicySpec("state-abs-mlp", "MLP on absolute state + previous action; world-frame actions",
                   "absolute", "world", "mlp", "c0"),
    )},
}
STATE_POLICIES: tuple[str, ...] = tuple(n for n, s in POLICIES.items() if s.state_only)


def get_policy(name: str) -> PolicySpec:
    try:
        return POLICIES[name]
    except KeyError:
        raise InputError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}") from None


# ---------------------------------------------------------------------------------------------
# Build, save, load
# ---------------------------------------------------------------------------------------------
@dataclass
class LoadedPolicy:
    """A policy with what rolling it out needs: its entry, tokenizer and (host) backbone."""

    spec: PolicySpec
    model: Any  # a PreTrainedPolicy
    tokenizer: Any
    backbone: Any = None  # geocond.model.backbone.Backbone for host policies
    rendering: dict | None = None  # render settings of the training images (policies that see them)


def build_policy(spec: PolicySpec, backbone_cfg, seed: int, values: dict[str, Any], data_widths: dict[str, int]) -> LoadedPolicy:
    """A fresh policy. ``values``: extra fields of the model's config (``settings.policy``);
    ``data_widths``: ``proprio_dim``/``vision_dim`` the training data has (defaults only)."""
    from geocond.inputs import INPUTS
    from geocond.serialization import dataclass_from_dict

    kind = INPUTS[spec.inputs]
    values = {**values, "condition": spec.condition, "seed": int(seed)}
    if kind.needs_vision:
        for key, width in data_widths.items():
            values.setdefault(key, width)
    else:
        values["proprio_dim"] = kind.width
    if spec.model == "mlp":
        from geocond.model.state_mlp import StateMLPConfig, StateMLPPolicy, mlp_tokenizer

        cfg = dataclass_from_dict(StateMLPConfig, values, f"policy {spec.name}: MLP config")
        return LoadedPolicy(spec, StateMLPPolicy(cfg), mlp_tokenizer())
    from geocond.model.backbone import load_backbone
    from geocond.model.policy import GeocondPolicy, PolicyConfig
    from geocond.model.tokenizer import load_tokenizer

    if not kind.needs_vision:
        values["num_cameras"] = 0  # the host without cameras: a (B, T, 0) vision input
    cfg = dataclass_from_dict(PolicyConfig, values, f"policy {spec.name}: policy config")
    backbone = load_backbone(backbone_cfg)
    return LoadedPolicy(spec, GeocondPolicy(cfg, backbone), load_tokenizer(backbone), backbone)


RENDERING_FILE = "rendering.json"


def save_policy(loaded: LoadedPolicy, directory) -> Path:
    """The model (``save_pretrained``), the state-policy marker, and the render settings of the
    images it was trained on (``rendering.json``), which every evaluation must match."""
    directory = loaded.model.save_pretrained(directory)
    if loaded.rendering is not None:
        (Path(directory) / RENDERING_FILE).write_text(json.dumps(loaded.rendering, indent=1, sort_keys=True) + "\n")
    spec = loaded.spec
    if spec.state_only:
        meta = {"format": MARKER_FORMAT, "policy": spec.name, "state": spec.inputs,
                "state_dim": loaded.model.config.proprio_dim, "action_frame": spec.action_frame,
                "model": spec.model}
        (Path(directory) / MARKER_FILE).write_text(json.dumps(meta, indent=1) + "\n")
    return Path(directory)


def saved_policy_name(directory) -> str:
    """The registry entry a saved policy folder holds."""
    directory = Path(directory)
    marker = directory / MARKER_FILE
    if marker.is_file():
        try:
            meta = json.loads(marker.read_text())
            name = meta["policy"]
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            raise InputError(f"{marker}: field 'policy' unreadable ({err})") from None
        if meta.get("format") != MARKER_FORMAT:
            raise InputError(f"{marker}: field 'format' is {meta.get('format')!r}, expected {MARKER_FORMAT!r}")
        return get_policy(name).name
    from geocond.model.policy import CONFIG_FILE

    path = directory / CONFIG_FILE
    if not path.is_file():
        raise InputError(f"{directory}: neither {MARKER_FILE} nor {CONFIG_FILE} (expected a policy saved by geocond train)")
    try:
        return get_policy(json.loads(path.read_text())["policy_config"]["condition"]).name
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise InputError(f"{path}: field 'policy_config.condition' unreadable ({err})") from None


def load_policy(directory, backbone_cfg) -> LoadedPolicy:
    """Reload a policy saved by :func:`save_policy`."""
    from geocond.inputs import INPUTS

    directory = Path(directory)
    spec = get_policy(saved_policy_name(directory))
    if spec.model == "mlp":
        from geocond.model.state_mlp import StateMLPPolicy, mlp_tokenizer

        loaded = LoadedPolicy(spec, StateMLPPolicy.from_pretrained(directory), mlp_tokenizer())
    else:
        from geocond.model.backbone import load_backbone
        from geocond.model.policy import GeocondPolicy
        from geocond.model.tokenizer import load_tokenizer

        backbone = load_backbone(backbone_cfg)
        model = GeocondPolicy.from_pretrained(directory, backbone_cfg, backbone=backbone)
        loaded = LoadedPolicy(spec, model, load_tokenizer(backbone), backbone)
    rendering = directory / RENDERING_FILE
    if INPUTS[spec.inputs].needs_vision:
        if not rendering.is_file():
            raise InputError(f"{rendering}: missing (the render settings of the policy's training images; "
                             "retrain the policy)")
        try:
            loaded.rendering = json.loads(rendering.read_text())
        except json.JSONDecodeError as err:
            raise InputError(f"{rendering}: not valid JSON ({err})") from None
    width = INPUTS[spec.inputs].width
    if width is not None and int(loaded.model.config.proprio_dim) != width:
        raise InputError(f"{directory}: proprio_dim {loaded.model.config.proprio_dim} != {spec.name}'s state width {width}")
    return loaded
