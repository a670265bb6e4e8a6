"""Parameter accounting on the real Qwen3.5-0.8B architecture, built on the meta device (no weights)."""

import json

import pytest
import torch

from geocond.cli import main
from geocond.conditions import CONDITIONS
from geocond.model.backbone import architecture_config, load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import build_policy
from geocond.model.params import PAPER_COUNTS, parameter_counts

torch.set_num_threads(1)

ATTN = ("q_proj", "k_proj", "v_proj", "o_proj")


def test_real_config_matches_the_architecture():
    c = architecture_config("qwen3.5-0.8b")
    t, v = c.text_config, c.vision_config
    assert (t.hidden_size, t.num_hidden_layers, t.intermediate_size, t.vocab_size) == (1024, 24, 3584, 248320)
    assert t.layer_types == ["linear_attention"] * 3 * 1 + ["full_attention"] + (["linear_attention"] * 3 + ["full_attention"]) * 5
    assert (t.linear_num_key_heads, t.linear_num_value_heads, t.linear_key_head_dim, t.linear_value_head_dim) == (16, 16, 128, 128)
    assert t.linear_conv_kernel_dim == 4
    assert (t.num_attention_heads, t.num_key_value_heads, t.head_dim) == (8, 2, 256)
    assert t.rope_parameters["rope_theta"] == 1e7 and t.rope_parameters["partial_rotary_factor"] == 0.25
    assert t.rope_parameters["mrope_section"] == [11, 11, 10]
    assert c.tie_word_embeddings and t.tie_word_embeddings
    assert (v.depth, v.hidden_size, v.num_heads, v.intermediate_size) == (12, 768, 12, 3072)
    assert (v.patch_size, v.temporal_patch_size, v.spatial_merge_size, v.out_hidden_size) == (16, 2, 2, 1024)


def test_meta_backbone_has_the_real_shapes_and_no_weights():
    bb = load_backbone(BackboneConfig("qwen3.5-0.8b"), meta=True)
    assert bb.is_meta
    assert sum(p.numel() for p in bb.text.parameters()) == 752_393_024
    gdn = bb.text.layers[0].linear_attn
    assert (gdn.in_proj_qkv.out_features, gdn.in_proj_z.out_features, gdn.in_proj_a.out_features) == (6144, 2048, 16)
    attn = bb.text.layers[3].self_attn
    assert attn.q_proj.out_features == 8 * 256 * 2  # query + output gate
    assert not any(p.requires_grad for p in bb.model.parameters())


@pytest.mark.parametrize(
    "targets, lora",
    [
        (ATTN, 1_081_344),
        (ATTN + ("in_proj_qkv",), 3_145_728),
        (ATTN + ("in_proj_qkv", "in_proj_z"), 4_030_464),
        (ATTN + ("in_proj_qkv", "in_proj_z", "out_proj"), 4_915_200),
    ],
)
def test_lora_counts_per_target_list(targets, lora):
    got = parameter_counts("qwen3.5-0.8b", GeocondConfig(lora_targets=targets), ["c0"], breakdown=True)["c0"]
    assert got["lora"] == lora
    assert got["head"] == 1024 * 512 + 512 + 512 * 56 + 56 == 553_528


def test_params_command_prints_counts_with_the_papers_differences(capsys):
    assert main(["params", "--backbone", "qwen3.5-0.8b", "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)
    assert list(counts) == list(CONDITIONS)
    c0 = counts["c0"]
    assert c0 == 4_030_464 + 1024 * (1536 + 8 + 7 + 1) + 553_528 == 6_173_240
    assert counts["c1"] - c0 == 6 * 2 + 2 + 2 * 1024 == 2_062
    assert counts["c2"] - c0 == 14 * 1024 == 14_336
    for gate in ("f0", "f0-shuffled", "b1"):
        assert counts[gate] - c0 == 18 * (6 * 16 + 16 + 1) == 2_034
    assert counts["c1"] - counts["f0"] == 28  # Sec. 2: "differs from f0 by 28 parameters"
    assert (max(counts.values()) - min(counts.values())) / min(counts.values()) < 0.0025
    assert abs(c0 - PAPER_COUNTS["c0"]) / PAPER_COUNTS["c0"] < 0.007


def test_an_input_width_of_1593_without_bias_reproduces_table_1_exactly():
    cfg = GeocondConfig(prev_action_steps=7, input_proj_bias=False)  # 1536 + 8 + 49 columns
    assert parameter_counts("qwen3.5-0.8b", cfg) == PAPER_COUNTS


def test_paper_profile_policy_settings_give_table_1s_counts():
    from pathlib import Path

    import yaml

    paper = yaml.safe_load((Path(__file__).resolve().parents[2] / "config/paper.yaml").read_text())
    assert parameter_counts("qwen3.5-0.8b", GeocondConfig(**paper["policy"])) == PAPER_COUNTS


def test_decay_projections_are_refused_as_lora_targets():
    from geocond.errors import InputError

    for bad in ("in_proj_a", "in_proj_b", "A_log", "dt_bias"):
        with pytest.raises(InputError, match="decay"):
            GeocondConfig(lora_targets=ATTN + (bad,))


def test_meta_policy_has_lora_only_on_the_targets():
    p = build_policy(GeocondConfig(condition="f0"), BackboneConfig("qwen3.5-0.8b"), meta=True)
    adapted = {n.split(".lora_A")[0].rsplit(".", 1)[-1] for n, _ in p.text.named_parameters() if ".lora_A" in n}
    assert adapted == set(GeocondConfig().lora_targets)
    n_attn = sum(1 for n, _ in p.text.named_parameters() if "self_attn.q_proj.lora_A" in n)
    n_gdn = sum(1 for n, _ in p.text.named_parameters() if "linear_attn.in_proj_qkv.lora_A" in n)
    assert (n_attn, n_gdn) == (6, 18)
    assert p.gate.weight.shape == (18, 16, 6)
