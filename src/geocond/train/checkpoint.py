"""Resumption: the training checkpoint and the fingerprint of the run it belongs to.

Every ``checkpoint_every`` steps the trainer writes the trainable weights, the optimizer state,
every random generator it draws from and the loss history to ``checkpoint.pt``
(:func:`save_checkpoint`, atomically), together with the run's fingerprint
(:func:`run_fingerprint`: the train and policy settings, the seed, a hash of the training data, the
trainable tensors' shapes, the geocond and torch versions, and what the caller adds, such as the
backbone). Started again with the same fingerprint, it continues from there
(:func:`load_matching_checkpoint`, :func:`restore_checkpoint`) and ends with the same saved policy
as an uninterrupted run. A checkpoint with any other fingerprint is deleted and the run starts
fresh, saying which fields differ.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

import geocond
from geocond.contracts import TrainingEpisode
from geocond.train.configuration import TrainConfig

CHECKPOINT_FILE = "checkpoint.pt"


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


def save_checkpoint(path: Path, fingerprint: dict, policy, optimizer, scheduler, generator, step: int,
                    history: list, elapsed: float) -> None:
    """Write the run's state at ``step`` to ``path`` (through a temporary file: never half a checkpoint)."""
    trainable = {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}
    tmp = path.with_suffix(".tmp")
    torch.save(
        {"fingerprint": fingerprint, "step": step, "trainable": trainable, "optimizer": optimizer.state_dict(),
         "scheduler": scheduler.state_dict(), "rng": _rng_state(generator), "history": history,
         "elapsed_s": elapsed},
        tmp,
    )
    os.replace(tmp, path)


def load_matching_checkpoint(path: Path, fingerprint: dict, device, log) -> dict | None:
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


def restore_checkpoint(ckpt: dict, policy, optimizer, scheduler, generator: torch.Generator) -> tuple[int, list, float]:
    """Put the state :func:`save_checkpoint` wrote back into the run; returns (step, loss history,
    elapsed seconds)."""
    with torch.no_grad():
        named = dict(policy.named_parameters())
        for n, v in ckpt["trainable"].items():
            named[n].copy_(v)
    optimizer.load_state_dict(ckpt["optimizer"])
    scheduler.load_state_dict(ckpt["scheduler"])
    generator.set_state(ckpt["rng"]["torch_generator"].cpu())
    torch.set_rng_state(ckpt["rng"]["torch_global"].cpu())
    return ckpt["step"], ckpt["history"], ckpt["elapsed_s"]
