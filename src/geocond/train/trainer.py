"""Behaviour cloning of one (condition, seed) policy on the manifest's training demonstrations.

Recipe (Sec. 2): whole demonstrations of the three tasks, jointly, one token per query frame after
the instruction prefix (every control step, or every ``open_loop_steps``-th in each of the
demonstration's phases: :class:`EpisodeBatcher`); the head predicts a chunk of K actions at every
token; L1 loss with
gripper-event proximity weighting; Gaussian noise on the previous-action input; frozen vision
features computed once per demonstration frame. f0-shuffled's gate features are permuted over the
valid timesteps of each episode with a fixed seed, during training only (the registry says which
conditions do this; nothing here names one).

Gripper-event proximity weighting (our definition; the paper does not give one): a gripper event is
a step where the sign of the commanded gripper action changes (open <-> close). The L1 of a target
action at step s is weighted by ``1 + event_weight * exp(-d_s / event_tau)``, where d_s is the
distance in steps from s to the nearest event of that demonstration. With the defaults (2.0, 3
steps) the action at an event counts three times, and the weight is back to ~1.1 ten steps away.
The reported L1 (``l1`` in the summary and the curve) is the plain, unweighted mean absolute error
over valid targets, so it is comparable across recipes; the optimised objective is the weighted one.

Resumption: every ``checkpoint_every`` steps the trainer writes the trainable weights, the
optimizer state, every random generator it draws from and the loss history to ``checkpoint.pt``
(atomically), together with the run's fingerprint (:func:`run_fingerprint`: the train and policy
settings, the seed, a hash of the training data, the trainable tensors' shapes, the geocond and torch
versions, and what the caller adds, such as the backbone). Started again with the same fingerprint,
it continues from there and ends with the same saved policy as an uninterrupted run. A checkpoint
with any other fingerprint is deleted and the run starts fresh, saying which fields differ.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from geocond.conditions import get_condition
from geocond.contracts import PolicyInputs, TrainingEpisode
from geocond.errors import InputError
from geocond.actions import GRIPPER, gripper_events, previous_actions
from geocond.features import shuffle_valid

CHECKPOINT_FILE = "checkpoint.pt"


@dataclass
class TrainConfig:
    """Optimisation settings of one training run (paper profile: 3,000 steps at batch 32)."""

    steps: int = 3000
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.0
    warmup_steps: int = 100
    grad_clip: float = 1.0
    prev_action_noise_std: float = 0.05
    event_weight: float = 2.0
    event_tau: float = 3.0
    log_every: int = 50
    checkpoint_every: int = 500
    converged_max_l1: float = 0.5
    shuffle_seed: int = 0

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "log_every", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"train config: field {name!r} must be >= 1; got {getattr(self, name)}")
        if self.lr <= 0:
            raise InputError(f"train config: field 'lr' must be > 0; got {self.lr}")
        if self.checkpoint_every % self.log_every:
            # Checkpoints sit on log boundaries so the curve survives a resume unchanged.
            raise InputError(f"train config: field 'checkpoint_every' ({self.checkpoint_every}) must be a "
                             f"multiple of 'log_every' ({self.log_every})")


def event_distance(actions: np.ndarray) -> np.ndarray:
    """Steps from each step to the nearest gripper event (:func:`geocond.actions.gripper_events`)."""
    events = np.flatnonzero(gripper_events(actions[:, GRIPPER]))
    steps = np.arange(len(actions))
    if len(events) == 0:
        return np.full(len(actions), np.inf)
    return np.abs(steps[:, None] - events[None, :]).min(axis=1).astype(np.float64)


def event_weights(actions: np.ndarray, weight: float, tau: float) -> np.ndarray:
    """Per-step loss weight 1 + weight * exp(-d / tau) (module docstring)."""
    return 1.0 + weight * np.exp(-event_distance(actions) / tau)


def chunk_targets(actions: np.ndarray, chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """Targets (T, K, 7) with target[t, k] = actions[t + k], and a (T, K) mask of steps in the demo."""
    T = len(actions)
    idx = np.arange(T)[:, None] + np.arange(chunk)[None, :]
    mask = idx < T
    return actions[np.minimum(idx, T - 1)], mask


@dataclass
class Batch:
    inputs: PolicyInputs
    targets: torch.Tensor  # (B, T, K, 7)
    mask: torch.Tensor  # (B, T, K) bool
    weights: torch.Tensor  # (B, T, K)

    def to(self, device: torch.device) -> "Batch":
        if device.type == "cpu":
            return self
        return Batch(self.inputs.to(device), self.targets.to(device), self.mask.to(device), self.weights.to(device))


class EpisodeBatcher:
    """Draws batches of whole token sequences (right-padded) with its own torch.Generator.

    With ``open_loop_steps`` n > 1 a policy is queried every n control steps, so its token
    sequence is the frames t = p, p + n, p + 2n, ... of an episode: the batcher draws an episode
    and a phase p (every phase of every demonstration is a sequence of its own). Each token keeps
    its per-frame inputs and full-rate targets (actions t..t+K-1, the last executed actions as
    the previous action), exactly what the rollout feeds at a query frame.

    Gate features of conditions that shuffle them in training are permuted once per episode, with
    ``shuffle_seed``, when the batcher is built: a fixed scrambling, the same in every run.
    """

    def __init__(self, episodes: list[TrainingEpisode], condition: str, chunk: int, tokenizer,
                 cfg: TrainConfig, generator: torch.Generator, prev_action_steps: int = 1,
                 open_loop_steps: int = 1):
        if not episodes:
            raise InputError("training: no demonstrations to train on")
        self.cond = get_condition(condition)  # the registry entry (what the condition feeds where)
        self.cfg = cfg
        self.chunk = chunk
        self.generator = generator
        self.families = self.cond.feature_families
        for ep in episodes:
            for fam in self.families:
                if fam not in ep.features:
                    raise InputError(f"episode {ep.episode_id}: condition {condition!r} needs feature {fam!r}")
        self.episodes = episodes
        self.gate_override: dict[int, np.ndarray] = {}
        if self.cond.shuffle_gate_features_in_training:
            rng = np.random.default_rng(cfg.shuffle_seed)
            for i, ep in enumerate(episodes):
                self.gate_override[i] = shuffle_valid(ep.features[self.cond.gate_features], ep.valid, rng)
        self.instruction_ids, self.instruction_mask = tokenizer.encode([ep.instruction for ep in episodes])
        self._targets = [chunk_targets(ep.actions, chunk) for ep in episodes]
        # Per-step weights laid out like the chunk targets: weight[t, k] is that of step t + k.
        self._weights = [
            chunk_targets(event_weights(ep.actions, cfg.event_weight, cfg.event_tau)[:, None], chunk)[0][..., 0]
            for ep in episodes
        ]
        self.prev_action_steps = int(prev_action_steps)
        self._prev = [previous_actions(ep.actions, self.prev_action_steps) for ep in episodes]
        # (episode, query frames) of every token sequence; with n = 1 one per episode, all frames.
        n = int(open_loop_steps)
        self._sequences = [(i, np.arange(phase, ep.length, n)) for i, ep in enumerate(episodes)
                           for phase in range(min(n, ep.length))]

    def features_of(self, i: int, family: str) -> np.ndarray:
        if family == self.cond.gate_features and i in self.gate_override:
            return self.gate_override[i]
        return self.episodes[i].features[family]

    def sample(self) -> Batch:
        return self.batch(torch.randint(len(self._sequences), (self.cfg.batch_size,), generator=self.generator).tolist())

    def batch(self, drawn: list[int]) -> Batch:
        """The batch of token sequences ``drawn`` (indices into every (episode, phase) sequence, the
        episodes' order, phase 0 first); ``sample`` draws them."""
        sequences = [self._sequences[j] for j in drawn]
        idx = [i for i, _ in sequences]
        T = max(len(frames) for _, frames in sequences)
        B = len(idx)

        def pad(arrays: list[np.ndarray]) -> torch.Tensor:
            out = np.zeros((B, T) + arrays[0].shape[1:], dtype=np.float32)
            for b, (a, (_, frames)) in enumerate(zip(arrays, sequences)):
                out[b, : len(frames)] = a[frames]
            return torch.from_numpy(out)

        prev = pad([self._prev[i] for i in idx])
        noise = torch.randn(prev.shape, generator=self.generator) * self.cfg.prev_action_noise_std
        # the gripper command is binary; noise only the arm's motion, in every step of the history
        if self.prev_action_steps:
            noise.view(B, T, self.prev_action_steps, -1)[..., GRIPPER] = 0.0
        targets = pad([self._targets[i][0] for i in idx])
        mask = pad([self._targets[i][1] for i in idx]).bool()
        weights = pad([self._weights[i] for i in idx])
        inputs = PolicyInputs(
            instruction_ids=self.instruction_ids[idx],
            instruction_mask=self.instruction_mask[idx],
            vision=pad([self.episodes[i].vision for i in idx]),
            proprio=pad([self.episodes[i].proprio for i in idx]),
            prev_action=prev + noise,
            features={fam: pad([self.features_of(i, fam) for i in idx]) for fam in self.families},
        )
        return Batch(inputs=inputs, targets=targets, mask=mask, weights=weights)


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
    optimizer = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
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
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
    optimizer.step()
    scheduler.step()
    return plain.detach()


@dataclass
class TrainResult:
    summary: dict
    curve: list[tuple[int, float]] = field(default_factory=list)


def _rng_state(generator: torch.Generator) -> dict:
    return {"torch_generator": generator.get_state(), "torch_global": torch.get_rng_state()}


def episodes_sha256(episodes: list[TrainingEpisode]) -> str:
    """One hash of everything the trainer reads from its demonstrations, in order."""
    h = hashlib.sha256()
    for ep in episodes:
        h.update(f"{ep.episode_id}\0{ep.task}\0{ep.instruction}\0".encode())
        arrays = [ep.actions, ep.proprio, ep.vision, ep.valid] + [ep.features[f] for f in sorted(ep.features)]
        for a in arrays:
            a = np.ascontiguousarray(a)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
    return h.hexdigest()


def run_fingerprint(policy, episodes: list[TrainingEpisode], cfg: TrainConfig, seed: int,
                    provenance: dict | None = None) -> dict:
    """What a checkpoint belongs to: resuming is exact only when all of it is the same."""
    import geocond

    return json.loads(json.dumps({
        "train": asdict(cfg),
        "policy": asdict(policy.config),
        "seed": int(seed),
        "data_sha256": episodes_sha256(episodes),
        "trainable": {n: list(p.shape) for n, p in policy.named_parameters() if p.requires_grad},
        "geocond": geocond.__version__,
        "torch": torch.__version__,
        "provenance": provenance or {},
    }, default=str))


def fingerprint_differences(saved: dict | None, current: dict) -> list[str]:
    """Dotted names of the fingerprint fields that differ (one level into dicts), for the log."""
    if not isinstance(saved, dict):
        return ["fingerprint (the checkpoint has none)"]
    out = []
    for key in sorted(set(saved) | set(current)):
        a, b = saved.get(key), current.get(key)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict) and key != "trainable":
            out += [f"{key}.{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif key in ("trainable", "data_sha256"):
            out.append(f"{key} (changed)")
        else:
            out.append(f"{key}: {a!r} -> {b!r}")
    return out


def _save_checkpoint(path: Path, fingerprint: dict, policy, optimizer, scheduler, generator, step: int,
                     history: list, elapsed: float) -> None:
    trainable = {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}
    tmp = path.with_suffix(".tmp")
    torch.save(
        {"fingerprint": fingerprint, "step": step, "trainable": trainable, "optimizer": optimizer.state_dict(),
         "scheduler": scheduler.state_dict(), "rng": _rng_state(generator), "history": history,
         "elapsed_s": elapsed},
        tmp,
    )
    os.replace(tmp, path)


def _load_matching_checkpoint(path: Path, fingerprint: dict, device, log) -> dict | None:
    """The checkpoint at ``path`` if it was made by this very run; otherwise delete it and say why."""
    if not path.is_file():
        return None
    try:
        ckpt = torch.load(path, weights_only=False, map_location=device)
        saved = ckpt.get("fingerprint") if isinstance(ckpt, dict) else None
    except Exception as err:  # a truncated or foreign file: nothing to resume from
        ckpt, saved = None, None
        log(f"[train] {path} is unreadable ({type(err).__name__}: {err}); starting fresh")
        path.unlink()
        return None
    differences = fingerprint_differences(saved, fingerprint)
    if differences:
        log(f"[train] {path} was made by another run; starting fresh. Differs: " + "; ".join(differences))
        path.unlink()
        return None
    return ckpt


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
                             open_loop_steps=policy.config.open_loop_steps)
    params, optimizer, scheduler = make_optimizer(policy, cfg)
    step, history, elapsed = 0, [], 0.0
    ckpt_path = workdir / CHECKPOINT_FILE
    fingerprint = run_fingerprint(policy, episodes, cfg, seed, provenance)
    ckpt = _load_matching_checkpoint(ckpt_path, fingerprint, device, log)
    if ckpt is not None:
        with torch.no_grad():
            named = dict(policy.named_parameters())
            for n, v in ckpt["trainable"].items():
                named[n].copy_(v)
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        generator.set_state(ckpt["rng"]["torch_generator"].cpu())
        torch.set_rng_state(ckpt["rng"]["torch_global"].cpu())
        step, history, elapsed = ckpt["step"], ckpt["history"], ckpt["elapsed_s"]
        log(f"[train] resumed from {ckpt_path} at step {step}/{cfg.steps}")

    policy.train()
    started = time.perf_counter() - elapsed
    interval: list[float] = []
    while step < cfg.steps:
        plain = optimization_step(policy, batcher.sample().to(device), params, optimizer, scheduler, cfg)
        step += 1
        interval.append(float(plain))
        if step % cfg.log_every == 0 or step == cfg.steps:
            mean_l1 = float(np.mean(interval))
            history.append([step, mean_l1])
            interval = []
            log(f"[train] step {step}/{cfg.steps} l1 {mean_l1:.4f} ({time.perf_counter() - started:.0f} s)")
        if step % cfg.checkpoint_every == 0 and step < cfg.steps:
            _save_checkpoint(ckpt_path, fingerprint, policy, optimizer, scheduler, generator, step, history,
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
    Path(summary_path).write_text(json.dumps(result.summary, indent=2) + "\n")
    with open(curve_path, "w") as fh:
        fh.write("step\tl1\n")
        for s, v in result.curve:
            fh.write(f"{s}\t{v!r}\n")
