"""The trainer's multi-tensor AdamW and clipping update the weights bit for bit as torch's
per-parameter loop does (its CPU default)."""

import copy
import math

import torch

from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import build_policy
from geocond.train.configuration import TrainConfig
from geocond.train.loop import make_optimizer


def test_the_trainers_optimizer_steps_are_bit_identical_to_torchs_per_parameter_loop():
    cfg = TrainConfig(steps=10, warmup_steps=1, grad_clip=1.0)
    policy = build_policy(GeocondConfig(condition="c2"), BackboneConfig("tiny"))
    reference = copy.deepcopy(policy)
    params, optimizer, _ = make_optimizer(policy, cfg)
    ref_params = [p for p in reference.parameters() if p.requires_grad]
    ref_optimizer = torch.optim.AdamW(ref_params, lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=False)
    initial = [p.detach().clone() for p in params]
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        for p, q in zip(params, ref_params):
            p.grad = torch.randn(p.shape, generator=gen) * 0.3  # large enough that clipping scales them
            q.grad = p.grad.clone()
        norm = torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip, foreach=True)
        ref_norm = torch.nn.utils.clip_grad_norm_(ref_params, cfg.grad_clip, foreach=False)
        assert torch.equal(norm, ref_norm) and float(norm) > cfg.grad_clip and math.isfinite(float(norm))
        optimizer.step()
        ref_optimizer.step()
    assert all(torch.equal(p, q) for p, q in zip(params, ref_params))
    assert not any(torch.equal(p, p0) for p, p0 in zip(params, initial))  # every weight moved
