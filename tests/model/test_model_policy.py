"""The policy on the tiny host (same transformers classes as Qwen3.5-0.8B, random weights), CPU."""

import pytest
import torch

from geocond.conditions import CONDITIONS
from geocond.contracts import PolicyInputs
from geocond.errors import InputError
from geocond.features import FEATURE_DIMS
from geocond.model.backbone import load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import FORBIDDEN_LORA_TARGETS, GeocondConfig
from geocond.model.factory import build_policy
from geocond.model.modeling_geocond import GeocondPolicy
from geocond.model.tokenizer import load_tokenizer

torch.set_num_threads(1)

TINY = BackboneConfig("tiny")
D_V = 32  # tiny vision hidden size


def make_inputs(B=2, T=6, L=5, seed=0, prev_steps=1, with_ids=True):
    g = torch.Generator().manual_seed(seed)
    return PolicyInputs(
        instruction_ids=torch.randint(3, 250, (B, L), generator=g) if with_ids else None,
        vision=torch.randn(B, T, 2 * D_V, generator=g),
        proprio=torch.randn(B, T, 8, generator=g),
        prev_action=torch.randn(B, T, 7 * prev_steps, generator=g),
        features={f: torch.randn(B, T, d, generator=g) for f, d in FEATURE_DIMS.items()},
    )


def slice_step(inp, b, t):
    return PolicyInputs(
        instruction_ids=None,
        vision=inp.vision[b:b + 1, t:t + 1],
        proprio=inp.proprio[b:b + 1, t:t + 1],
        prev_action=inp.prev_action[b:b + 1, t:t + 1],
        features={k: v[b:b + 1, t:t + 1] for k, v in inp.features.items()},
    )


def perturb(policy, seed=1):
    """Make every trainable part non-trivial (LoRA B and the gate start at zero)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for n, p in policy.named_parameters():
            if p.requires_grad:
                p.add_(torch.randn(p.shape, generator=g) * 0.2)


@pytest.mark.parametrize("condition", list(CONDITIONS))
def test_forward_shape_for_every_condition(condition):
    policy = build_policy(GeocondConfig(condition=condition), TINY)
    out = policy(make_inputs())
    assert out.shape == (2, 6, 8, 7)
    assert torch.isfinite(out).all()


def test_missing_feature_family_is_a_clear_error():
    policy = build_policy(GeocondConfig(condition="f0"), TINY)
    inp = make_inputs()
    inp.features.pop("g")
    with pytest.raises(InputError, match="'f0' needs feature family 'g'"):
        policy(inp)
    inp = make_inputs()
    inp.proprio = inp.proprio[..., :5]
    with pytest.raises(InputError, match="proprio"):
        policy(inp)


def test_condition_registry_drives_the_modules():
    for name, cond in CONDITIONS.items():
        p = build_policy(GeocondConfig(condition=name), TINY)
        assert (p.gate is not None) == cond.uses_gate
        assert (p.token_embed is not None) == (cond.token_embed_dim is not None)
        extra = 0 if cond.token_features is None else (cond.token_embed_dim or FEATURE_DIMS[cond.token_features])
        assert p.input_proj.in_features == 2 * D_V + 8 + 7 + extra


def test_lora_never_touches_decay_projections_or_vision():
    policy = build_policy(GeocondConfig(condition="f0"), TINY)
    lora_names = [n for n, p in policy.named_parameters() if "lora_" in n]
    assert lora_names
    for n in lora_names:
        assert not any(f".{f}." in n for f in FORBIDDEN_LORA_TARGETS), n
        assert "visual" not in n
    gdn = policy.base_text.layers[0].linear_attn
    assert type(gdn.in_proj_a) is torch.nn.Linear and type(gdn.in_proj_b) is torch.nn.Linear
    assert not gdn.A_log.requires_grad and not gdn.dt_bias.requires_grad
    assert hasattr(gdn.in_proj_qkv, "lora_A") and hasattr(gdn.in_proj_z, "lora_A")
    assert not hasattr(gdn.out_proj, "lora_A")
    # the vision tower stays frozen and unadapted
    bb = load_backbone(TINY)
    assert not any(p.requires_grad for p in bb.visual.parameters())


def test_outputs_are_causal_over_steps():
    policy = build_policy(GeocondConfig(condition="f0"), TINY)
    perturb(policy)
    a = make_inputs(seed=0)
    b = make_inputs(seed=0)
    b.vision[:, 4:] += 1.0
    b.features["g"][:, 4:] -= 1.0
    with torch.no_grad():
        oa, ob = policy(a), policy(b)
    assert torch.equal(oa[:, :4], ob[:, :4])
    assert not torch.allclose(oa[:, 4:], ob[:, 4:])


@pytest.mark.parametrize("condition, prev_steps", [("f0", 1), ("c1", 1), ("f0", 7)])
def test_streaming_equals_full_sequence(condition, prev_steps):
    policy = build_policy(GeocondConfig(condition=condition, prev_action_steps=prev_steps), TINY)
    perturb(policy)
    policy.eval()
    if policy.gate is not None:
        assert policy.gate.scale.abs().min() > 0  # the gate adapter is exercised in both modes
    T = 12
    inp = make_inputs(B=1, T=T, L=6, prev_steps=prev_steps)
    with torch.no_grad():
        full = policy(inp)[0]
        state = policy.start_episode(inp.instruction_ids)
        chunks = torch.stack([policy.step(state, slice_step(inp, 0, t)) for t in range(T)])
    assert chunks.shape == (T, 8, 7)
    assert (chunks - full).abs().max() <= 1e-4


def test_gate_changes_streamed_actions_once_trained():
    policy = build_policy(GeocondConfig(condition="f0"), TINY)
    inp = make_inputs(B=1, T=4)
    with torch.no_grad():
        before = policy(inp)
        policy.gate.scale.fill_(1.0)
        after = policy(inp)
    assert not torch.allclose(before, after)


def test_left_padded_batch_matches_unpadded_rows():
    policy = build_policy(GeocondConfig(condition="f0"), TINY)
    perturb(policy)
    tok = load_tokenizer(load_backbone(TINY))
    ids, mask = tok.encode(["put the bowl on the plate", "pick up the black bowl next to the ramekin"])
    assert not mask[0].all() and mask[1].all()
    inp = make_inputs(B=2, T=5)
    inp.instruction_ids, inp.instruction_mask = ids, mask
    with torch.no_grad():
        batched = policy(inp)
        for b in range(2):
            row_ids = ids[b:b + 1, mask[b]]
            single = PolicyInputs(row_ids, inp.vision[b:b + 1], inp.proprio[b:b + 1], inp.prev_action[b:b + 1],
                                  {k: v[b:b + 1] for k, v in inp.features.items()})
            assert (policy(single) - batched[b:b + 1]).abs().max() < 1e-4
        # streaming with a padded prefix too
        state = policy.start_episode(ids, mask)
        streamed = torch.stack([policy.step_batch(state, PolicyInputs(
            None, inp.vision[:, t:t + 1], inp.proprio[:, t:t + 1], inp.prev_action[:, t:t + 1],
            {k: v[:, t:t + 1] for k, v in inp.features.items()}))[:, 0] for t in range(5)], dim=1)
    assert (streamed - batched).abs().max() < 1e-4


def test_save_and_reload_give_identical_actions(tmp_path):
    cfg = GeocondConfig(condition="c1", seed=3)
    policy = build_policy(cfg, TINY)
    perturb(policy)
    inp = make_inputs()
    with torch.no_grad():
        want = policy(inp)
    policy.save_pretrained(tmp_path / "pol", policy="c1")
    assert (tmp_path / "pol" / "lora" / "adapter_model.safetensors").is_file()
    again = GeocondPolicy.from_pretrained(tmp_path / "pol", backbone_cfg=TINY)
    assert again.config == policy.config
    assert again.trainable_parameters() == policy.trainable_parameters()
    with torch.no_grad():
        assert torch.equal(again(inp), want)


def test_from_pretrained_reports_a_missing_folder(tmp_path):
    with pytest.raises(InputError, match="config.json: missing"):
        GeocondPolicy.from_pretrained(tmp_path, backbone_cfg=TINY)


def test_tiny_host_is_deterministic_and_seeded():
    a = build_policy(GeocondConfig(), TINY)
    b = build_policy(GeocondConfig(), TINY)
    inp = make_inputs()
    with torch.no_grad():
        assert torch.equal(a(inp), b(inp))
    c = build_policy(GeocondConfig(), BackboneConfig("tiny", seed=1))
    with torch.no_grad():
        assert not torch.equal(a(inp), c(inp))


def test_prev_action_steps_sets_the_prev_action_width():
    policy = build_policy(GeocondConfig(prev_action_steps=8), TINY)
    assert policy(make_inputs(prev_steps=8)).shape == (2, 6, 8, 7)
    with pytest.raises(InputError, match="prev_action"):
        policy(make_inputs(prev_steps=1))


def test_state_only_policy_without_cameras():
    policy = build_policy(GeocondConfig(condition="c2", num_cameras=0), TINY)
    inp = make_inputs(B=1, T=4)
    inp.vision = inp.vision[..., :0]
    assert policy.input_proj.in_features == 8 + 7 + 14
    with torch.no_grad():
        full = policy(inp)[0]
        state = policy.start_episode(inp.instruction_ids)
        streamed = torch.stack([policy.step(state, slice_step(inp, 0, t)) for t in range(4)])
    assert (streamed - full).abs().max() <= 1e-4


def test_bfloat16_host_runs():
    policy = build_policy(GeocondConfig(condition="f0"), BackboneConfig("tiny", dtype="bfloat16"))
    assert policy.embed_tokens.weight.dtype == torch.bfloat16
    assert policy.input_proj.weight.dtype == torch.float32
    out = policy(make_inputs())
    assert out.dtype == torch.float32 and torch.isfinite(out).all()


def test_padded_batch_gradients_are_finite():
    policy = build_policy(GeocondConfig(condition="f0"), TINY)
    ids, mask = load_tokenizer(load_backbone(TINY)).encode(["a", "pick up the black bowl"])
    inp = make_inputs(B=2, T=4)
    inp.instruction_ids, inp.instruction_mask = ids, mask
    policy(inp).abs().mean().backward()
    grads = [p.grad for p in policy.parameters() if p.requires_grad and p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_same_seed_conditions_start_from_the_same_shared_weights():
    def weights(condition, seed=3):
        policy = build_policy(GeocondConfig(condition=condition, seed=seed), TINY)
        return {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}

    c0, f0, c1, c2 = weights("c0"), weights("f0"), weights("c1"), weights("c2")
    shared = [n for n in c0 if n in f0]
    assert any("lora_A" in n for n in shared) and "head.fc1.weight" in shared and "input_proj.weight" in shared
    for name in shared:
        assert torch.equal(c0[name], f0[name]), name  # f0 adds only the gate
    width = c0["input_proj.weight"].shape[1]
    for other in (c1, c2):  # c1 / c2 add token-feature columns (and c1 its embedding)
        assert torch.equal(other["input_proj.weight"][:, :width], c0["input_proj.weight"])
        assert other["input_proj.weight"].shape[1] > width
        for name in c0:
            if name != "input_proj.weight":
                assert torch.equal(other[name], c0[name]), name
    assert not torch.equal(weights("c0", seed=4)["head.fc1.weight"], c0["head.fc1.weight"])


def test_a_policy_cannot_execute_more_actions_per_query_than_its_chunk():
    from geocond.model.configuration_state_mlp import StateMLPConfig

    assert GeocondConfig(open_loop_steps=8).open_loop_steps == 8
    for make in (GeocondConfig, StateMLPConfig):
        for n in (0, 9):
            with pytest.raises(InputError, match=r"field 'open_loop_steps': .*expected 1..chunk \(8\)"):
                make(open_loop_steps=n)
