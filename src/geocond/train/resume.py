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

A checkpoint is two files, so that nothing in it is executed: ``checkpoint.json`` (the fingerprint,
the step, the loss history, the scheduler's state: plain JSON, read first) and ``checkpoint.pt``
(tensors and plain types only: the trainable weights, the optimizer state, the generators' states),
which is read only when the JSON matches this run and names the SHA-256 of that very ``.pt``, and
then with ``torch.load(weights_only=True)``. ``results/`` may be on a shared file system: a
planted pickle is never unpickled with code.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

import geocond
from geocond.contracts import TrainingEpisode
from geocond.errors import GeocondError, InputError
from geocond.files import open_appending, output_folder, replacing, write_text
from geocond.hashing import sha256_file
from geocond.train.configuration import TrainConfig

CHECKPOINT_FILE = "checkpoint.pt"
CHECKPOINT_META_FILE = "checkpoint.json"


LOCK_FILE = ".geocond-train.lock"


@contextlib.contextmanager
def training_lock(out: Path):
    """Hold ``out``'s training lock for the ``with`` body: a second ``geocond train`` on the same
    folder stops at once instead of writing the same checkpoint and policy (an empty lock file stays)."""
    out = output_folder(out)
    try:
        fh = open_appending(out / LOCK_FILE, "a", what="training lock")
    except OSError as err:
        raise InputError(f"--out {out}: cannot write there ({err.strerror or err})") from None
    with fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise GeocondError(f"{out / LOCK_FILE}: locked by another geocond train writing the same --out; "
                               "wait for it to finish or stop it") from None
        yield


def checkpoint_files(path: Path) -> tuple[Path, Path]:
    """(tensors ``.pt``, plain ``.json``) of the checkpoint at ``path``."""
    path = Path(path)
    return path, path.with_name(CHECKPOINT_META_FILE)


def remove_checkpoint(path: Path) -> None:
    for f in checkpoint_files(path):
        f.unlink(missing_ok=True)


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
    """Write the run's state at ``step`` to ``path`` and its ``checkpoint.json`` (each through a
    temporary file; the JSON names the tensors file's hash, so a kill between the two renames leaves
    a pair that does not match, which the next run discards)."""
    tensors_path, meta_path = checkpoint_files(path)
    trainable = {n: p.detach().clone() for n, p in policy.named_parameters() if p.requires_grad}
    with replacing(tensors_path) as tmp:
        torch.save({"trainable": trainable, "optimizer": optimizer.state_dict(), "rng": _rng_state(generator)}, tmp)
        tensors_sha256 = sha256_file(tmp)
    meta = {"fingerprint": fingerprint, "step": step, "history": history, "elapsed_s": elapsed,
            "scheduler": scheduler.state_dict(), "tensors_sha256": tensors_sha256}
    write_text(meta_path, json.dumps(meta) + "\n")


def load_matching_checkpoint(path: Path, fingerprint: dict, device, log) -> dict | None:
    """The checkpoint at ``path`` if it was made by this very run; otherwise delete it and say why.
    Its JSON is read first; the tensors only when the fingerprint and the file's hash match, and
    without unpickling code (``weights_only=True``)."""
    tensors_path, meta_path = checkpoint_files(path)
    if not tensors_path.is_file() and not meta_path.is_file():
        return None

    def discard(why: str) -> None:
        log(f"[train] {tensors_path}: {why}; starting fresh")
        remove_checkpoint(tensors_path)

    try:
        meta = json.loads(meta_path.read_text())
        saved = meta.get("fingerprint") if isinstance(meta, dict) else None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        discard(f"its {meta_path.name} is missing or unreadable ({type(err).__name__})")
        return None
    differences = fingerprint_differences(saved, fingerprint)
    if differences:
        discard("made by another run. Differs: " + "; ".join(differences))
        return None
    if not tensors_path.is_file() or sha256_file(tensors_path) != meta.get("tensors_sha256"):
        discard(f"not the tensors file its {meta_path.name} was written with")
        return None
    try:
        tensors = torch.load(tensors_path, weights_only=True, map_location=device)
    except Exception as err:  # noqa: BLE001 - anything but plain tensors: nothing to resume from
        discard(f"unreadable as tensors ({type(err).__name__}: {str(err).splitlines()[0][:200] if str(err) else ''})")
        return None
    return {**meta, **tensors}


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
