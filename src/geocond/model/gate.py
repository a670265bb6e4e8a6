"""Decay-gate adapter (Eq. 1): a_{t,h} <- a_{t,h} + lambda_l * tanh(W_h g_t + b_h) on every GDN layer.

Implemented as a forward hook on each gated-deltanet layer's ``in_proj_a`` (whose output is the
per-head decay logit a, shape B x S x heads): no transformers code is copied. lambda = 0 and b = 0
at init and W ~ N(0, init_std), so the adapter is an exact no-op at initialisation; it has
``feature_dim * heads + heads + 1`` parameters per layer (113 for heads = 16, feature_dim = 6).

The features of the sequence being processed are set on the adapter before each forward
(``with adapter.conditioning(g, mask): ...``); the hook reads them, so it applies identically to a
full-sequence forward and to cached one-step decoding (where S = 1).
"""

from __future__ import annotations

from contextlib import contextmanager

import torch
from torch import nn


class DecayGateAdapter(nn.Module):
    def __init__(self, num_layers: int, num_heads: int, feature_dim: int, init_std: float = 0.02):
        super().__init__()
        self.num_layers, self.num_heads, self.feature_dim = num_layers, num_heads, feature_dim
        self.weight = nn.Parameter(torch.empty(num_layers, num_heads, feature_dim))  # W_h per layer
        self.bias = nn.Parameter(torch.zeros(num_layers, num_heads))  # b_h per layer
        self.scale = nn.Parameter(torch.zeros(num_layers))  # lambda_l
        nn.init.normal_(self.weight, mean=0.0, std=init_std)
        self._features: torch.Tensor | None = None
        self._mask: torch.Tensor | None = None
        self._handles: list = []
        self._layer_ids: list[int] = []

    # -- wiring -----------------------------------------------------------------------------------
    def attach(self, decay_projections: list[tuple[int, nn.Module]]) -> None:
        """Hook ``in_proj_a`` of each (layer index, GDN module); slot i of the adapter -> i-th GDN."""
        if len(decay_projections) != self.num_layers:
            raise ValueError(f"gate adapter has {self.num_layers} layers, host has {len(decay_projections)} GDN layers")
        self.detach()
        for slot, (layer_idx, gdn) in enumerate(decay_projections):
            proj = gdn.in_proj_a
            if proj.out_features != self.num_heads:
                raise ValueError(f"GDN layer {layer_idx}: in_proj_a has {proj.out_features} heads, adapter {self.num_heads}")
            self._handles.append(proj.register_forward_hook(self._make_hook(slot)))
            self._layer_ids.append(layer_idx)

    def detach(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles, self._layer_ids = [], []

    # -- conditioning context ---------------------------------------------------------------------
    def set_features(self, features: torch.Tensor | None, mask: torch.Tensor | None = None) -> None:
        """features (B, S, feature_dim) aligned with the S positions of the next forward; mask (B, S)
        marks where the gate term applies (False: instruction prefix / padding)."""
        if features is not None:
            if features.ndim != 3 or features.shape[-1] != self.feature_dim:
                raise ValueError(f"gate features must be (B, S, {self.feature_dim}); got {tuple(features.shape)}")
            if mask is not None and mask.shape != features.shape[:2]:
                raise ValueError(f"gate mask must be {tuple(features.shape[:2])}; got {tuple(mask.shape)}")
        self._features, self._mask = features, mask

    def clear(self) -> None:
        self._features, self._mask = None, None

    @contextmanager
    def conditioning(self, features: torch.Tensor | None, mask: torch.Tensor | None = None):
        self.set_features(features, mask)
        try:
            yield self
        finally:
            self.clear()

    # -- the patch itself -------------------------------------------------------------------------
    def delta(self, slot: int, features: torch.Tensor) -> torch.Tensor:
        """lambda_l * tanh(W g + b) for adapter slot ``slot``: (B, S, heads)."""
        return self.scale[slot] * torch.tanh(nn.functional.linear(features, self.weight[slot], self.bias[slot]))

    def _make_hook(self, slot: int):
        def hook(module, args, output):
            feats = self._features
            if feats is None:
                return None
            if feats.shape[:2] != output.shape[:2]:
                raise RuntimeError(
                    f"gate adapter: features cover {tuple(feats.shape[:2])} (B, S) positions but GDN layer "
                    f"{self._layer_ids[slot]} processes {tuple(output.shape[:2])}"
                )
            d = self.delta(slot, feats.to(self.weight.dtype))
            if self._mask is not None:
                d = d * self._mask.unsqueeze(-1).to(d.dtype)
            return output + d.to(output.dtype)

        return hook

    def extra_repr(self) -> str:
        return f"layers={self.num_layers}, heads={self.num_heads}, feature_dim={self.feature_dim}"
