"""Behaviour cloning of one (condition, seed) policy on the manifest's training demonstrations.

The loop draws batches (:mod:`geocond.train.batching`: the recipe's token sequences, chunked
targets and gripper-event weights), minimises the event-weighted L1 with AdamW under a linear
warm-up and cosine schedule, and checkpoints so that a killed run resumes exactly
(:mod:`geocond.train.resume`). The reported L1 (``l1`` in the summary and the curve) is the
plain, unweighted mean absolute error over valid targets, so it is comparable across recipes; the
optimised objective is the weighted one.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from geocond.contracts import TrainingEpisode
from geocond.files import write_text
from geocond.train.batching import Batch, EpisodeBatcher
from geocond.train.configuration import TrainConfig
from geocond.train.resume import CHECKPOINT_FILE, load_matching_checkpoint, restore_checkpoint, run_fingerprint, save_checkpoint


def l1_losses(pred: torch.Tensor, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """(weighted objective, plain L1) over the valid targets of a batch."""
    err = (pred - batch.targets).abs().mean(dim=-1)  # (B, T, K)
    m = batch.mask.to(err.dtype)
    plain = (err * m).sum() / m.sum().clamp_min(1.0)
    w = batch.weights * m
    weighted = (err * w).sum() / w.sum().clamp_min(1.0)
    return weighted, plain


def make_optimizer(policy, cfg: TrainConfig):
    """(trainable parameters, AdamW, schedule: linear warm-up then cosine decay to 0 at ``cfg.steps``)."""
    params = [p for p in policy.parameters() if p.requires_grad]
    # foreach: one multi-tensor kernel per update term instead of a Python loop over the parameters;
    # bit-identical updates (torch uses it by default on GPUs only)
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=True)
    warmup = max(1, cfg.warmup_steps)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda s: min(1.0, (s + 1) / warmup) * 0.5 * (1 + math.cos(math.pi * min(s, cfg.steps) / cfg.steps)),
    )
    return params, optimizer, scheduler


def optimization_step(policy, batch: Batch, params, optimizer, scheduler, cfg: TrainConfig) -> torch.Tensor:
    """One step of the recipe (forward, event-weighted L1, backward, clipping, AdamW, schedule);
    returns the batch's plain L1, detached (the trainer and bench/bench_gpu_paper.py share this)."""
    pred = policy(batch.inputs)
    objective, plain = l1_losses(pred, batch)
    optimizer.zero_grad(set_to_none=True)
    objective.backward()
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip, foreach=True)
    optimizer.step()
    scheduler.step()
    return plain.detach()


def compiled(policy):
    """``policy`` under torch.compile (inductor, static shapes: the batcher pads every batch to one
    length, so a run compiles one graph; docs/benchmarks.md, "Training step")."""
    return torch.compile(policy, dynamic=False)


@dataclass
class TrainResult:
    summary: dict
    curve: list[tuple[int, float]] = field(default_factory=list)


def train_policy(
    policy,
    episodes: list[TrainingEpisode],
    tokenizer,
    cfg: TrainConfig,
    seed: int,
    workdir: Path,
    device: torch.device | str = "cpu",
    log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
    stop_after: int | None = None,
    provenance: dict | None = None,
) -> TrainResult:
    """Train ``policy`` in place on ``device``; checkpoints go to ``workdir``. ``stop_after`` ends
    the run early after that many steps (as if killed right after a checkpoint; used by the resume
    test). ``provenance`` (JSON-able) joins the checkpoint's fingerprint: what else the run depends on."""
    device = torch.device(device)
    policy.to(device)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    batcher = EpisodeBatcher(episodes, policy.config.condition, policy.config.chunk, tokenizer, cfg, generator,
                             prev_action_steps=policy.config.prev_action_steps,
                             open_loop_steps=policy.config.open_loop_steps, pad_to_longest=cfg.compile)
    params, optimizer, scheduler = make_optimizer(policy, cfg)
    step, history, elapsed = 0, [], 0.0
    ckpt_path = workdir / CHECKPOINT_FILE
    fingerprint = run_fingerprint(policy, episodes, cfg, seed, provenance)
    ckpt = load_matching_checkpoint(ckpt_path, fingerprint, device, log)
    if ckpt is not None:
        step, history, elapsed = restore_checkpoint(ckpt, policy, optimizer, scheduler, generator)
        log(f"[train] resumed from {ckpt_path} at step {step}/{cfg.steps}")

    policy.train()
    forward = compiled(policy) if cfg.compile else policy
    started = time.perf_counter() - elapsed
    interval: list[float] = []
    while step < cfg.steps:
        plain = optimization_step(forward, batcher.sample().to(device), params, optimizer, scheduler, cfg)
        step += 1
        interval.append(float(plain))
        if step % cfg.log_every == 0 or step == cfg.steps:
            mean_l1 = float(np.mean(interval))
            history.append([step, mean_l1])
            interval = []
            log(f"[train] step {step}/{cfg.steps} l1 {mean_l1:.4f} ({time.perf_counter() - started:.0f} s)")
        if step % cfg.checkpoint_every == 0 and step < cfg.steps:
            save_checkpoint(ckpt_path, fingerprint, policy, optimizer, scheduler, generator, step, history,
                            time.perf_counter() - started)
            if stop_after is not None and step >= stop_after:
                log(f"[train] stopping after step {step} (stop_after)")
                return TrainResult(summary={}, curve=[tuple(h) for h in history])
    wall = time.perf_counter() - started
    final_l1 = history[-1][1] if history else float("nan")
    summary = {
        "condition": policy.config.condition,
        "seed": seed,
        "steps": step,
        "batch_size": cfg.batch_size,
        "final_l1": final_l1,
        "per_interval_l1": {str(s): v for s, v in history},
        "converged": bool(final_l1 <= cfg.converged_max_l1),
        "converged_max_l1": cfg.converged_max_l1,
        "trainable_parameters": policy.trainable_parameters(),
        "episodes": len(episodes),
        "train_config": asdict(cfg),
        "device": str(device),
        "wall_s": wall,
    }
    return TrainResult(summary=summary, curve=[tuple(h) for h in history])


def write_summary(result: TrainResult, summary_path: Path, curve_path: Path) -> None:
    write_text(summary_path, json.dumps(result.summary, indent=2) + "\n")
    write_text(curve_path, "step\tl1\n" + "".join(f"{s}\t{v!r}\n" for s, v in result.curve))
