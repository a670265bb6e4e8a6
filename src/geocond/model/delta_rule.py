"""The GDN layers' CPU kernels: the gated delta rule and the causal depthwise convolution.

transformers' Qwen3.5 gated-deltanet layer looks up its kernels as module globals of
``transformers.models.qwen3_5.modeling_qwen3_5`` at call time (``torch_chunk_gated_delta_rule``,
``causal_conv1d_fn``); without ``flash-linear-attention`` / ``causal-conv1d`` (never on CPU) they are
its torch reference code. :func:`install_cpu_kernels` wraps both so that CPU tensors take the paths
below and every other device (and every call these paths do not cover) goes to transformers' own
function unchanged. Nothing of the layer's forward is copied.

* **Gated delta rule, whole sequence.** A training sequence of the tiny host is ~40 tokens
  (instruction + one token per 8-step query). With no recurrent state in or out (no cache: every
  training forward), the rule over a sequence of T tokens is, per head, with ``q``, ``k``
  L2-normalised, ``q`` scaled by ``1/sqrt(d_k)`` and ``c = cumsum(g)``::

      E = exp(c_i - c_j) for i >= j, else 0        (the decay between tokens j and i)
      A = beta_i (k_i . k_j) E_ij for i > j         (strictly lower triangular)
      U = (I + A)^-1 (beta * v)                     (the delta rule's corrected values)
      O = ((q_i . k_j) E_ij) U

  which is transformers' chunked algorithm with one chunk of exactly T tokens and no state to
  carry: one triangular solve and two products per head instead of a Python loop over 16-token
  chunks, and a hand-written backward (:class:`WholeSequenceDeltaRule`) instead of autograd's
  graph of a few hundred small operators. Sequences longer than
  :data:`WHOLE_SEQUENCE_MAX_TOKENS` (the T x T products outgrow the chunked ones), calls with a
  state (streaming evaluation) and explicit ``chunk_size`` calls take transformers' function with
  :data:`CPU_DELTA_RULE_CHUNK`-token chunks.
* **Causal depthwise convolution.** The layer hands its q/k/v projection to the convolution as a
  transposed view (channels before time); a depthwise kernel of 4 taps is four shifted
  multiply-adds over the contiguous (batch, time, channel) memory, which stays contiguous for the
  layer's next transpose, instead of a copy, a oneDNN grouped convolution and a copy back; its
  backward (:class:`ShiftedSiluConv`) is the same shifted sum.

Both compute what transformers' reference code computes, to float32 rounding (tests/model/test_model_delta_rule.py);
they round differently, so a policy trained with them differs from one trained without in late digits.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F

# Tokens per chunk of transformers' chunked delta rule where it still runs on CPU (long sequences,
# a recurrent state in or out). Its default, 64, is slower there (docs/benchmarks.md).
CPU_DELTA_RULE_CHUNK = 16
# The longest sequence the whole-sequence path takes; longer ones are chunked. Its T x T products
# cost as much as the chunked rule's at ~48-56 tokens (B = 16, 4 heads of 16; bench/bench_train.py's
# training layout is ~40 tokens).
WHOLE_SEQUENCE_MAX_TOKENS = 48
L2NORM_EPS = 1e-6  # transformers' l2norm in the delta rule (FLA's value)


def _l2norm(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(x / sqrt(|x|^2 + eps), 1 / sqrt(|x|^2 + eps)), as transformers' ``l2norm``."""
    inv = torch.rsqrt((x * x).sum(-1, keepdim=True) + L2NORM_EPS)
    return x * inv, inv


def _l2norm_backward(grad: torch.Tensor, normed: torch.Tensor, inv: torch.Tensor) -> torch.Tensor:
    return inv * (grad - normed * (normed * grad).sum(-1, keepdim=True))


def whole_sequence_forward(q, k, v, g, beta, l2norm: bool):
    """The rule's output (N, T, d_v) for float32 inputs with heads folded into the batch (``q``, ``k``
    (N, T, d_k), ``v`` (N, T, d_v), ``g``, ``beta`` (N, T)), and what its backward reads."""
    T = q.shape[-2]
    if l2norm:
        qn, q_inv = _l2norm(q)
        kn, k_inv = _l2norm(k)
    else:
        qn, kn, q_inv, k_inv = q, k, None, None
    scale = q.shape[-1] ** -0.5
    qs = qn * scale
    c = g.cumsum(-1)
    above = torch.ones(T, T, dtype=torch.bool, device=q.device).triu(1)
    decay = (c.unsqueeze(-1) - c.unsqueeze(-2)).masked_fill(above, float("-inf")).exp()  # E, lower incl.
    qk = qs @ kn.mT
    kk = kn @ kn.mT
    attn = qk * decay  # (q_i . k_j) E_ij
    beta_rows = beta.unsqueeze(-1)
    system = kk * decay * beta_rows  # A below the diagonal; the solve reads neither diagonal nor upper part
    values = torch.linalg.solve_triangular(system, v * beta_rows, upper=False, unitriangular=True)  # U
    out = attn @ values
    saved = (qs, kn, v, beta, decay, qk, kk, attn, system, values, qn, q_inv, k_inv)
    return out, saved


class WholeSequenceDeltaRule(torch.autograd.Function):
    """:func:`whole_sequence_forward` with a hand-written backward: in eager mode a few dozen
    operators instead of autograd's graph of the forward's."""

    @staticmethod
    def forward(ctx, q, k, v, g, beta, l2norm: bool):
        out, saved = whole_sequence_forward(q, k, v, g, beta, l2norm)
        ctx.l2norm, ctx.scale = l2norm, q.shape[-1] ** -0.5
        ctx.save_for_backward(*saved)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        qs, kn, v, beta, decay, qk, kk, attn, system, values, qn, q_inv, k_inv = ctx.saved_tensors
        beta_rows = beta.unsqueeze(-1)
        grad_values = attn.mT @ grad_out
        # U = M^-1 (beta v) with M = I + A: dU -> M^-T dU is the gradient of beta v, and -(M^-T dU) U^T of A
        grad_bv = torch.linalg.solve_triangular(system.mT, grad_values, upper=True, unitriangular=True)
        grad_attn = grad_out @ values.mT
        grad_system = -(grad_bv @ values.mT).tril(-1)
        grad_v = grad_bv * beta_rows
        grad_system_decay = grad_system * decay
        grad_beta = (grad_bv * v).sum(-1) + (grad_system_decay * kk).sum(-1)
        grad_kk = grad_system_decay * beta_rows
        grad_qk = grad_attn * decay
        # E_ij = exp(c_i - c_j): its gradient, times E, goes to c_i and against c_j
        grad_exponent = (grad_attn * qk + grad_system * kk * beta_rows) * decay
        grad_c = grad_exponent.sum(-1) - grad_exponent.sum(-2)
        grad_g = grad_c.flip(-1).cumsum(-1).flip(-1)
        grad_qs = grad_qk @ kn
        grad_kn = grad_qk.mT @ qs + (grad_kk + grad_kk.mT) @ kn
        grad_qn = grad_qs * ctx.scale
        if ctx.l2norm:
            grad_q = _l2norm_backward(grad_qn, qn, q_inv)
            grad_k = _l2norm_backward(grad_kn, kn, k_inv)
        else:
            grad_q, grad_k = grad_qn, grad_kn
        return grad_q, grad_k, grad_v, grad_g, grad_beta, None


def whole_sequence_delta_rule(query, key, value, g, beta, use_qk_l2norm_in_kernel: bool = False) -> torch.Tensor:
    """transformers' ``torch_chunk_gated_delta_rule`` output for inputs of its layout ((B, T, H, d)
    and (B, T, H)) with no initial state and no final state, over the whole sequence at once."""
    dtype = query.dtype
    B, T, num_k_heads, _ = key.shape
    num_v_heads, v_dim = value.shape[-2:]
    if num_k_heads != num_v_heads:  # grouped value heads, as transformers repeats them
        query = query.repeat_interleave(num_v_heads // num_k_heads, dim=2)
        key = key.repeat_interleave(num_v_heads // num_k_heads, dim=2)

    def heads_first(x):  # (B, T, H, ...) -> (B * H, T, ...) float32
        x = x.transpose(1, 2).to(torch.float32)
        return x.reshape(B * num_v_heads, *x.shape[2:])

    inputs = [heads_first(x) for x in (query, key, value, g, beta)]
    if torch.compiler.is_compiling():  # the compiler differentiates the forward itself (and caches the result)
        out = whole_sequence_forward(*inputs, bool(use_qk_l2norm_in_kernel))[0]
    else:
        out = WholeSequenceDeltaRule.apply(*inputs, bool(use_qk_l2norm_in_kernel))
    return out.view(B, num_v_heads, T, v_dim).transpose(1, 2).contiguous().to(dtype)


def records_gradients(x: torch.Tensor) -> bool:
    """Whether autograd records a call on ``x``: training's forward. Rollouts run without autograd
    and keep transformers' kernels, so a saved policy's actions do not depend on this module."""
    return torch.is_grad_enabled() and x.requires_grad


def takes_whole_sequence(query, initial_state, output_final_state: bool, kwargs: dict) -> bool:
    """Whether a delta-rule call is one :func:`whole_sequence_delta_rule` computes."""
    return (query.device.type == "cpu" and records_gradients(query) and initial_state is None
            and not output_final_state
            and query.shape[1] <= WHOLE_SEQUENCE_MAX_TOKENS
            and "chunk_size" not in kwargs and kwargs.get("cu_seqlens") is None)


def shifted_conv_forward(x: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """The causal depthwise convolution of ``x`` (B, T, C) with ``taps`` (K, C): out[t] = sum_k
    taps[k] * x[t - K + 1 + k], zeros before the start."""
    seq_len, K = x.shape[1], taps.shape[0]
    padded = F.pad(x, (0, 0, K - 1, 0))
    out = padded[:, :seq_len] * taps[0]
    for tap in range(1, K):
        out = out + padded[:, tap:tap + seq_len] * taps[tap]
    return out


class ShiftedSiluConv(torch.autograd.Function):
    """silu(:func:`shifted_conv_forward`) for frozen taps, with a hand-written backward: the
    gradient is the same shifted sum over the padded output gradient, with the taps reversed
    (autograd's would fill and scatter a padded buffer per tap)."""

    @staticmethod
    def forward(ctx, x, taps):
        pre = shifted_conv_forward(x, taps)
        ctx.save_for_backward(taps, pre)
        return F.silu(pre)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        taps, pre = ctx.saved_tensors
        seq_len, K = grad_out.shape[1], taps.shape[0]
        grad_pre = F.pad(torch.ops.aten.silu_backward(grad_out, pre), (0, 0, 0, K - 1))
        grad_x = grad_pre[:, K - 1:K - 1 + seq_len] * taps[0]
        for tap in range(1, K):
            grad_x = grad_x + grad_pre[:, K - 1 - tap:K - 1 - tap + seq_len] * taps[tap]
        return grad_x, None


def shifted_causal_conv1d(hidden_states, weight, bias=None, activation=None):
    """transformers' ``causal_conv1d_fn`` (depthwise, causal, dilation 1) as shifted multiply-adds:
    ``hidden_states`` (B, C, T), ``weight`` (C, K); returns (B, C, T) as a transposed view of
    contiguous (B, T, C) memory."""
    from transformers.activations import ACT2FN

    x = hidden_states.transpose(1, 2).to(weight.dtype)  # (B, T, C): the layer's contiguous projection
    taps = weight.t()  # (K, C)
    if (activation in ("silu", "swish") and bias is None and not weight.requires_grad
            and not torch.compiler.is_compiling()):  # the compiler differentiates the forward itself
        out = ShiftedSiluConv.apply(x, taps)
    else:
        out = shifted_conv_forward(x, taps)
        if bias is not None:
            out = out + bias
        if activation is not None:
            out = ACT2FN[activation](out)
    return out.to(hidden_states.dtype).transpose(1, 2)


def takes_shifted_conv(hidden_states, kwargs: dict) -> bool:
    return (hidden_states.device.type == "cpu" and records_gradients(hidden_states) and kwargs.get("dilation", 1) == 1
            and kwargs.get("seq_idx") is None and kwargs.get("cu_seqlens") is None)


def install_cpu_kernels() -> None:
    """Route CPU calls of the GDN layers' delta rule and convolution to this module's paths
    (module docstring). Idempotent; other devices and uncovered calls pass through unchanged."""
    from transformers.models.qwen3_5 import modeling_qwen3_5

    chunked = modeling_qwen3_5.torch_chunk_gated_delta_rule
    if not getattr(chunked, "geocond_cpu_kernel", False):
        @functools.wraps(chunked)
        def delta_rule(query, key, value, g, beta, initial_state=None, output_final_state=False,
                       use_qk_l2norm_in_kernel=False, **kwargs):
            if takes_whole_sequence(query, initial_state, output_final_state, kwargs):
                return whole_sequence_delta_rule(query, key, value, g, beta, use_qk_l2norm_in_kernel), None
            if query.device.type == "cpu" and "chunk_size" not in kwargs:
                kwargs["chunk_size"] = CPU_DELTA_RULE_CHUNK
            return chunked(query, key, value, g=g, beta=beta, initial_state=initial_state,
                           output_final_state=output_final_state, use_qk_l2norm_in_kernel=use_qk_l2norm_in_kernel,
                           **kwargs)

        delta_rule.geocond_cpu_kernel = True
        modeling_qwen3_5.torch_chunk_gated_delta_rule = delta_rule

    conv = modeling_qwen3_5.causal_conv1d_fn
    if not getattr(conv, "geocond_cpu_kernel", False):
        @functools.wraps(conv)
        def causal_conv1d(hidden_states, weight, bias=None, activation=None, **kwargs):
            if takes_shifted_conv(hidden_states, kwargs):
                return shifted_causal_conv1d(hidden_states, weight, bias, activation)
            return conv(hidden_states, weight, bias, activation=activation, **kwargs)

        causal_conv1d.geocond_cpu_kernel = True
        modeling_qwen3_5.causal_conv1d_fn = causal_conv1d
