"""Host loading: shipped architectures, checkpoint folders, clear errors."""

import pytest
import torch

from geocond.errors import InputError
from geocond.model.backbone import architecture_config, load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import build_policy
from geocond.model.modeling_geocond import GeocondPolicy

torch.set_num_threads(1)


def test_tiny_host_has_the_hybrid_pattern_and_is_frozen():
    bb = load_backbone(BackboneConfig("tiny"))
    assert type(bb.text).__name__ == "Qwen3_5TextModel" and type(bb.visual).__name__ == "Qwen3_5VisionModel"
    assert bb.text_config.layer_types == ["linear_attention"] * 3 + ["full_attention"]
    assert not any(p.requires_grad for p in bb.model.parameters())
    assert bb.folder is None


def test_checkpoint_folder_loads_text_and_vision_from_the_same_weights(tmp_path):
    from transformers import Qwen3_5ForConditionalGeneration

    torch.manual_seed(5)
    full = Qwen3_5ForConditionalGeneration._from_config(architecture_config("tiny"))
    full.save_pretrained(tmp_path / "ckpt")
    bb = load_backbone(BackboneConfig(str(tmp_path / "ckpt")))
    assert bb.folder == tmp_path / "ckpt"
    saved = dict(full.model.named_parameters())
    for name, p in bb.model.named_parameters():
        assert torch.equal(p, saved[name]), name
        assert not p.requires_grad


def test_unknown_sources_are_clear_errors(tmp_path):
    with pytest.raises(InputError, match="not a shipped architecture"):
        load_backbone(BackboneConfig("no-such-org/no-such-model"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="config.json"):
        load_backbone(BackboneConfig(str(tmp_path / "empty")))
    with pytest.raises(InputError, match="dtype"):
        BackboneConfig("tiny", dtype="int8")


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from transformers import Qwen3_5ForConditionalGeneration

    folder = tmp_path_factory.mktemp("ckpt") / "tiny"
    Qwen3_5ForConditionalGeneration._from_config(architecture_config("tiny")).save_pretrained(folder)
    return folder


def broken_copy(src, dest, damage):
    import shutil

    shutil.copytree(src, dest)
    damage(dest)
    return str(dest)


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "config.json").write_text('{"model_type": "qwen3_5", '), "config.json: not valid JSON"),
    (lambda d: (d / "config.json").write_text("[1, 2]"), "field 'model_type' missing"),
    (lambda d: (d / "model.safetensors").unlink(), "folder has no weights"),
    (lambda d: (d / "model.safetensors").write_bytes(b"\x00" * 64), "could not be loaded as Qwen3.5"),
])
def test_broken_checkpoint_folder_gets_one_message_naming_the_folder(tiny_checkpoint, tmp_path, damage, message):
    folder = broken_copy(tiny_checkpoint, tmp_path / "broken", damage)
    with pytest.raises(InputError, match=message) as err:
        load_backbone(BackboneConfig(folder))
    assert "broken" in str(err.value)


def test_checkpoint_folder_without_a_tokenizer_is_named(tiny_checkpoint):
    from geocond.model.tokenizer import load_tokenizer

    with pytest.raises(InputError, match="no tokenizer files"):
        load_tokenizer(load_backbone(BackboneConfig(str(tiny_checkpoint))))


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "model.safetensors").unlink(), "missing policy weights"),
    (lambda d: (d / "lora" / "adapter_model.safetensors").write_bytes(b"xx"), "LoRA weights unreadable"),
])
def test_incomplete_saved_policy_folder_is_named(tmp_path, damage, message):
    build_policy(GeocondConfig(), BackboneConfig("tiny")).save_pretrained(tmp_path / "p", policy="c0")
    folder = broken_copy(tmp_path / "p", tmp_path / "broken", damage)
    with pytest.raises(InputError, match=message):
        GeocondPolicy.from_pretrained(folder, backbone_cfg=BackboneConfig("tiny"))


def test_a_backbone_wraps_one_policy_only_and_can_be_reused_for_loading(tmp_path):
    bb = load_backbone(BackboneConfig("tiny"))
    policy = GeocondPolicy(GeocondConfig(), bb)
    with pytest.raises(InputError, match="fresh backbone"):
        GeocondPolicy(GeocondConfig(), bb)
    policy.save_pretrained(tmp_path / "p", policy="c0")
    bb2 = load_backbone(BackboneConfig("tiny"))
    again = GeocondPolicy.from_pretrained(tmp_path / "p", backbone=bb2)
    assert again.trainable_parameters() == build_policy(GeocondConfig(), BackboneConfig("tiny")).trainable_parameters()


def test_cpu_delta_rule_chunks_give_the_default_chunks_outputs_and_gradients():
    from transformers.models.qwen3_5 import modeling_qwen3_5

    host = load_backbone(BackboneConfig("tiny")).model  # installs the CPU kernels
    from geocond.model.delta_rule import install_cpu_kernels

    install_cpu_kernels()  # a second load wraps nothing twice
    wrapped = modeling_qwen3_5.torch_chunk_gated_delta_rule
    assert getattr(wrapped, "geocond_cpu_kernel", False)
    assert not getattr(wrapped.__wrapped__, "geocond_cpu_kernel", False)
    torch.manual_seed(0)
    embeds = torch.randn(2, 150, host.config.text_config.hidden_size, requires_grad=True)  # > one 64-token chunk
    outputs, grads = [], []
    for chunks in (wrapped, wrapped.__wrapped__):  # ours, then transformers' default (64)
        modeling_qwen3_5.torch_chunk_gated_delta_rule = chunks
        try:
            out = host.language_model(inputs_embeds=embeds).last_hidden_state
        finally:
            modeling_qwen3_5.torch_chunk_gated_delta_rule = wrapped
        (grad,) = torch.autograd.grad(out.square().sum(), embeds)
        outputs.append(out.detach())
        grads.append(grad)
    assert torch.allclose(outputs[0], outputs[1], atol=1e-5)
    assert torch.allclose(grads[0], grads[1], atol=1e-4, rtol=1e-4)



def test_a_saved_policy_names_the_host_it_was_trained_on_and_reads_it_back(tmp_path, tiny_checkpoint):
    from geocond.model.saved_policy import SavedPolicyConfig

    identities = {}
    for name, cfg in {"tiny": BackboneConfig("tiny"), "seed 7": BackboneConfig("tiny", seed=7),
                      "bfloat16": BackboneConfig("tiny", dtype="bfloat16"),
                      "checkpoint": BackboneConfig(str(tiny_checkpoint))}.items():
        policy = build_policy(GeocondConfig(), cfg)
        policy.save_pretrained(tmp_path / name, policy="c0")
        saved = SavedPolicyConfig.read(tmp_path / name)
        assert saved.backbone == policy.backbone_identity
        seed = None if name == "checkpoint" else cfg.seed  # a checkpoint's weights do not depend on it
        assert (saved.backbone.source, saved.backbone.seed, saved.backbone.dtype) == (cfg.source, seed, cfg.dtype)
        identities[name] = saved.backbone
    # the files' hash tells the shipped architecture from a checkpoint of it; seed and dtype are fields
    assert identities["tiny"].files_sha256 == identities["seed 7"].files_sha256 == identities["bfloat16"].files_sha256
    assert identities["checkpoint"].files_sha256 != identities["tiny"].files_sha256
    assert len(set(identities.values())) == 4


def test_a_checkpoints_identity_changes_with_its_config_file(tmp_path, tiny_checkpoint):
    import json
    import shutil

    from geocond.model.backbone import backbone_identity

    cfg = BackboneConfig(str(tiny_checkpoint))
    before = backbone_identity(cfg, tiny_checkpoint).files_sha256
    other = tmp_path / "other"
    shutil.copytree(tiny_checkpoint, other)
    meta = json.loads((other / "config.json").read_text())
    meta["text_config"]["rms_norm_eps"] = 1e-3
    (other / "config.json").write_text(json.dumps(meta))
    assert backbone_identity(cfg, other).files_sha256 != before
    shutil.copy(tiny_checkpoint / "config.json", other / "config.json")
    assert backbone_identity(cfg, other).files_sha256 == before


@pytest.mark.parametrize("host, named", [
    (BackboneConfig("tiny", seed=7), "backbone.seed: 0 in training vs 7 here"),
    (BackboneConfig("tiny", dtype="bfloat16"), "backbone.dtype: 'float32' in training vs 'bfloat16' here"),
])
def test_a_policy_is_refused_on_a_host_it_was_not_trained_on_naming_each_field(tmp_path, host, named):
    from geocond.model.factory import create_policy, load_policy, save_policy
    from geocond.policies import get_policy

    trained = create_policy(get_policy("state-rel"), BackboneConfig("tiny"), 0, {}, {})
    save_policy(trained, tmp_path / "policy")
    assert load_policy(tmp_path / "policy", BackboneConfig("tiny")).model.config.seed == 0
    with pytest.raises(InputError, match="trained on another host") as err:
        load_policy(tmp_path / "policy", host)
    assert named in str(err.value) and "config.json" in str(err.value)


def test_a_checkpoint_host_is_the_same_host_wherever_its_folder_lies(tmp_path, tiny_checkpoint):
    import shutil
    from importlib import resources

    from geocond.model.configuration_backbone import HOSTS_DIR
    from geocond.model.factory import create_policy, load_policy, save_policy
    from geocond.model.tokenizer import TINY_TOKENIZER_DIR
    from geocond.policies import get_policy

    folder = shutil.copytree(tiny_checkpoint, tmp_path / "ckpt")
    for name in ("tokenizer.json", "tokenizer_config.json"):
        (folder / name).write_bytes(resources.files("geocond").joinpath(*HOSTS_DIR, TINY_TOKENIZER_DIR, name).read_bytes())
    save_policy(create_policy(get_policy("state-rel"), BackboneConfig(str(folder)), 0, {}, {}), tmp_path / "p")
    moved = shutil.copytree(folder, tmp_path / "moved")
    load_policy(tmp_path / "p", BackboneConfig(str(moved), seed=3))  # same files: accepted
    with pytest.raises(InputError, match="backbone.files_sha256"):
        load_policy(tmp_path / "p", BackboneConfig("tiny"))
