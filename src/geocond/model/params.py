"""Trainable-parameter accounting (Table 1), on the meta device: the real architecture, no weights.

Default recipe on ``qwen3.5-0.8b`` (hidden 1024, 24 layers, 18 GDN + 6 attention):

* LoRA r=16 on q/k/v/o of the 6 attention layers (1,081,344) and on in_proj_qkv (2,064,384) and
  in_proj_z (884,736) of the 18 GDN layers: 4,030,464. in_proj_qkv + in_proj_z is the GDN's QKV
  projection (Qwen3-Next fuses it as ``in_proj_qkvz``; Qwen3.5 splits it). The decay projections
  in_proj_a / in_proj_b and A_log / dt_bias are never adapted.
* input projection Linear(1536 vision + 8 proprio + 7 previous action [+ token features], 1024):
  1,589,248 for c0; c1 adds 2 columns + its 6->2 layer (2,062), c2 adds 14 columns (14,336).
* action head Linear(1024, 512) + GELU + Linear(512, 8*7): 553,528.
* gate adapter (f0, f0-shuffled, b1): 18 x (6*16 + 16 + 1) = 2,034.

c0 = 6,173,240 against the paper's 6,215,224: the paper's count has 41,984 = 41 x 1024 more, i.e.
41 more input-projection columns than 8 proprio + 1 previous action. Exact matches need e.g.
``prev_action_steps=7`` with ``input_proj_bias=False`` (8 + 49 columns, no bias) or
``proprio_dim=7, prev_action_steps=7``; ``prev_action_steps=8`` (the last chunk's worth) lands
at 6,223,416 (+0.13%). Without in_proj_z (the narrow "q/k/v/o + in_proj_qkv" reading) c0 is
884,736 lower (5,288,504, -14.9%). All condition *differences* match the paper exactly.
"""

from __future__ import annotations

from dataclasses import replace

from geocond.conditions import CONDITIONS
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import build_policy

PAPER_COUNTS: dict[str, int] = {
    "c0": 6_215_224,
    "c1": 6_217_286,
    "c2": 6_229_560,
    "f0": 6_217_258,
    "f0-shuffled": 6_217_258,
    "b1": 6_217_258,
}


def parameter_counts(backbone: str = "qwen3.5-0.8b", policy_cfg=None, conditions=None, breakdown: bool = False):
    """{condition: trainable parameter count} (or {condition: {part: count}} with ``breakdown``),
    for policies on a shipped architecture built on the meta device."""
    base = policy_cfg if policy_cfg is not None else GeocondConfig()
    out = {}
    for name in conditions or CONDITIONS:
        policy = build_policy(replace(base, condition=name), BackboneConfig(source=backbone), meta=True)
        out[name] = policy.trainable_breakdown() if breakdown else policy.trainable_parameters()
        del policy
    return out
