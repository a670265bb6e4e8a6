"""geocond.model.delta_rule: the GDN layers' CPU training kernels compute what transformers'
reference kernels compute (float32, forward and gradients), and only training calls take them."""

import pytest
import torch

from geocond.model import delta_rule
from geocond.model.backbone import load_backbone
from geocond.model.configuration_backbone import BackboneConfig


def transformers_kernels():
    """transformers' own delta rule and convolution (under geocond's wrappers, if installed)."""
    from transformers.models.qwen3_5 import modeling_qwen3_5

    delta_rule.install_cpu_kernels()
    return (modeling_qwen3_5.torch_chunk_gated_delta_rule.__wrapped__,
            modeling_qwen3_5.causal_conv1d_fn.__wrapped__)


def random_gdn_inputs(B, T, k_heads, v_heads, dim, seed=0):
    gen = torch.Generator().manual_seed(seed)
    q, k = (torch.randn(B, T, k_heads, dim, generator=gen) for _ in range(2))
    v = torch.randn(B, T, v_heads, dim, generator=gen)
    g = -torch.rand(B, T, v_heads, generator=gen) * 4  # log decays, as the layer's -exp(A) softplus(.)
    beta = torch.rand(B, T, v_heads, generator=gen)
    return [x.requires_grad_() for x in (q, k, v, g, beta)]


def outputs_and_gradients(fn, inputs, seed=1):
    out = fn(*inputs)
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(seed))
    return out.detach(), torch.autograd.grad((out * weights).sum(), inputs)


@pytest.mark.parametrize("B, T, k_heads, v_heads, l2norm", [
    (3, 41, 4, 4, True),   # the tiny host's layout: instruction + 8-step queries
    (2, 1, 4, 4, True),
    (2, delta_rule.WHOLE_SEQUENCE_MAX_TOKENS, 2, 4, True),   # grouped value heads, the longest whole sequence
    (2, 17, 4, 4, False),
])
@pytest.mark.parametrize("chunk", [64, 16])
def test_whole_sequence_delta_rule_gives_the_chunked_rules_outputs_and_gradients(B, T, k_heads, v_heads, l2norm,
                                                                                  chunk):
    chunked, _ = transformers_kernels()
    inputs = random_gdn_inputs(B, T, k_heads, v_heads, 16)
    ref, ref_grads = outputs_and_gradients(
        lambda q, k, v, g, b: chunked(q, k, v, g=g, beta=b, chunk_size=chunk, use_qk_l2norm_in_kernel=l2norm)[0],
        inputs)
    out, grads = outputs_and_gradients(
        lambda q, k, v, g, b: delta_rule.whole_sequence_delta_rule(q, k, v, g, b, use_qk_l2norm_in_kernel=l2norm),
        inputs)
    assert (out - ref).abs().max() <= 1e-5
    for name, grad, ref_grad in zip("qkvgb", grads, ref_grads):
        assert (grad - ref_grad).abs().max() <= 1e-5 * max(1.0, ref_grad.abs().max()), name


@pytest.mark.parametrize("with_bias, activation", [(False, "silu"), (True, "silu"), (False, None)])
def test_shifted_causal_conv_gives_the_convolutions_outputs_and_gradients(with_bias, activation):
    _, conv = transformers_kernels()
    gen = torch.Generator().manual_seed(0)
    projected = torch.randn(3, 41, 192, generator=gen, requires_grad=True)  # (B, T, C), as the layer's projection
    weight = torch.randn(192, 4, generator=gen)  # frozen, as the host's
    bias = torch.randn(192, generator=gen) if with_bias else None
    ref, ref_grads = outputs_and_gradients(lambda x: conv(x.transpose(1, 2), weight, bias, activation=activation),
                                           [projected])
    out, grads = outputs_and_gradients(
        lambda x: delta_rule.shifted_causal_conv1d(x.transpose(1, 2), weight, bias, activation), [projected])
    assert out.shape == ref.shape
    assert (out - ref).abs().max() <= 1e-5
    assert (grads[0] - ref_grads[0]).abs().max() <= 1e-5


def autograd_nodes(tensor) -> set[str]:
    """The class names of every node in ``tensor``'s backward graph."""
    seen, names, todo = set(), set(), [tensor.grad_fn]
    while todo:
        node = todo.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        names.add(type(node).__name__)
        todo.extend(next_node for next_node, _ in node.next_functions)
    return names


def test_training_calls_take_the_cpu_kernels_and_rollouts_keep_transformers_kernels():
    from transformers.models.qwen3_5 import modeling_qwen3_5

    chunked, _ = transformers_kernels()
    installed = modeling_qwen3_5.torch_chunk_gated_delta_rule
    q, k, v, g, beta = random_gdn_inputs(2, 20, 4, 4, 16)
    out, state = installed(q, k, v, g=g, beta=beta, use_qk_l2norm_in_kernel=True)
    assert state is None and "WholeSequenceDeltaRuleBackward" in autograd_nodes(out)
    longer = random_gdn_inputs(2, delta_rule.WHOLE_SEQUENCE_MAX_TOKENS + 1, 4, 4, 16)
    out, _ = installed(*longer[:3], g=longer[3], beta=longer[4], use_qk_l2norm_in_kernel=True)
    assert "WholeSequenceDeltaRuleBackward" not in autograd_nodes(out)  # chunked, as transformers does
    with torch.no_grad():  # a rollout: transformers' chunked rule, in geocond's 16-token CPU chunks, bit for bit
        ours = installed(q, k, v, g=g, beta=beta, initial_state=None, output_final_state=True,
                         use_qk_l2norm_in_kernel=True)
        theirs = chunked(q, k, v, g=g, beta=beta, chunk_size=delta_rule.CPU_DELTA_RULE_CHUNK,
                         output_final_state=True, use_qk_l2norm_in_kernel=True)
    assert torch.equal(ours[0], theirs[0]) and torch.equal(ours[1], theirs[1])


def test_training_convolutions_take_the_shifted_kernel_and_rollouts_keep_transformers_convolution():
    from transformers.models.qwen3_5 import modeling_qwen3_5

    _, conv = transformers_kernels()
    installed = modeling_qwen3_5.causal_conv1d_fn
    gen = torch.Generator().manual_seed(0)
    projected = torch.randn(2, 30, 192, generator=gen, requires_grad=True)
    weight = torch.randn(192, 4, generator=gen)
    assert "ShiftedSiluConvBackward" in autograd_nodes(installed(projected.transpose(1, 2), weight, None, "silu"))
    with torch.no_grad():
        assert torch.equal(installed(projected.transpose(1, 2), weight, None, activation="silu"),
                           conv(projected.transpose(1, 2), weight, None, activation="silu"))


def test_tiny_host_trains_through_the_cpu_kernels_to_transformers_kernels_outputs_and_gradients():
    from transformers.models.qwen3_5 import modeling_qwen3_5

    host = load_backbone(BackboneConfig("tiny")).model  # installs the kernels
    ours = (modeling_qwen3_5.torch_chunk_gated_delta_rule, modeling_qwen3_5.causal_conv1d_fn)
    theirs = transformers_kernels()
    embeds = torch.randn(4, 41, host.config.text_config.hidden_size, generator=torch.Generator().manual_seed(0),
                         requires_grad=True)
    results = []
    for kernels in (ours, theirs):
        modeling_qwen3_5.torch_chunk_gated_delta_rule, modeling_qwen3_5.causal_conv1d_fn = kernels
        try:
            results.append(outputs_and_gradients(lambda x: host.language_model(inputs_embeds=x).last_hidden_state,
                                                 [embeds]))
        finally:
            modeling_qwen3_5.torch_chunk_gated_delta_rule, modeling_qwen3_5.causal_conv1d_fn = ours
    (out, (grad,)), (ref, (ref_grad,)) = results
    assert (out - ref).abs().max() <= 1e-5
    assert (grad - ref_grad).abs().max() <= 1e-5 * max(1.0, ref_grad.abs().max())
