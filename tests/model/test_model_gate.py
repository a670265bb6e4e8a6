"""Decay-gate adapter (Eq. 1): exact no-op at init, per-layer parameter count, hook placement."""

import torch

from geocond.contracts import PolicyInputs
from geocond.model.backbone import gdn_layers, load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import build_policy
from geocond.model.gate import DecayGateAdapter

torch.set_num_threads(1)


def _inputs(B=2, T=5, L=4):
    g = torch.Generator().manual_seed(0)
    return PolicyInputs(torch.randint(3, 250, (B, L), generator=g), torch.randn(B, T, 64, generator=g),
                        torch.randn(B, T, 8, generator=g), torch.randn(B, T, 7, generator=g),
                        {"g": torch.randn(B, T, 6, generator=g) * 3, "clock": torch.rand(B, T, 6, generator=g)})


def test_parameter_count_per_layer():
    gate = DecayGateAdapter(num_layers=18, num_heads=16, feature_dim=6)
    assert sum(p.numel() for p in gate.parameters()) == 18 * 113 == 2034
    assert torch.count_nonzero(gate.scale) == 0 and torch.count_nonzero(gate.bias) == 0
    assert 0.015 < gate.weight.std().item() < 0.025


def test_exact_noop_at_init_bit_identical():
    for condition in ("f0", "b1"):
        policy = build_policy(GeocondConfig(condition=condition), BackboneConfig("tiny"))
        inp = _inputs()
        with torch.no_grad():
            with_gate = policy(inp)
            policy.gate.detach()  # hooks removed: the plain host
            without = policy(inp)
        assert torch.equal(with_gate, without)


def test_hook_adds_lambda_tanh_to_the_decay_logit():
    bb = load_backbone(BackboneConfig("tiny"))
    layers = gdn_layers(bb.text)
    assert [i for i, _ in layers] == [0, 1, 2]
    heads = layers[0][1].in_proj_a.out_features
    gate = DecayGateAdapter(len(layers), heads, 6)
    gate.attach(layers)
    with torch.no_grad():
        gate.scale.copy_(torch.tensor([0.5, -1.0, 2.0]))
        gate.bias.normal_()
    h = torch.randn(2, 3, bb.hidden_size)
    g = torch.randn(2, 3, 6)
    mask = torch.tensor([[False, True, True], [True, True, False]])
    proj = layers[1][1].in_proj_a
    base = torch.nn.functional.linear(h, proj.weight)
    with torch.no_grad(), gate.conditioning(g, mask):
        out = proj(h)
    want = base + (-1.0) * torch.tanh(g @ gate.weight[1].T + gate.bias[1]) * mask[..., None]
    assert torch.allclose(out, want, atol=1e-6)
    with torch.no_grad():
        assert torch.equal(proj(h), base)  # no features set: untouched
    gate.detach()
