"""``geocond params`` and ``geocond vision-features``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from geocond.errors import GeocondError, InputError


def _policy_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--proprio-dim", type=int, default=None, help="PolicyConfig.proprio_dim (default 8)")
    p.add_argument("--prev-action-steps", type=int, default=None, help="PolicyConfig.prev_action_steps (default 1)")
    p.add_argument("--lora-targets", default=None, help="comma-separated LoRA target module names")
    p.add_argument("--no-input-bias", action="store_true", help="input projection without bias")


def _policy_cfg(args):
    from geocond.model.policy import PolicyConfig

    kw = {}
    if args.proprio_dim is not None:
        kw["proprio_dim"] = args.proprio_dim
    if args.prev_action_steps is not None:
        kw["prev_action_steps"] = args.prev_action_steps
    if args.lora_targets:
        kw["lora_targets"] = tuple(t.strip() for t in args.lora_targets.split(",") if t.strip())
    if args.no_input_bias:
        kw["input_proj_bias"] = False
    return PolicyConfig(**kw)


def cmd_params(args) -> int:
    import torch

    from geocond.conditions import CONDITIONS
    from geocond.model.backbone import ARCHITECTURES
    from geocond.model.params import PAPER_COUNTS, parameter_counts

    torch.set_num_threads(1)
    if args.backbone not in ARCHITECTURES:
        raise InputError(f"--backbone {args.backbone!r}: expected a shipped architecture ({', '.join(ARCHITECTURES)})")
    conditions = args.condition or list(CONDITIONS)
    for c in conditions:
        if c not in CONDITIONS:
            raise InputError(f"--condition {c!r}: unknown; known: {', '.join(CONDITIONS)}")
    counts = parameter_counts(args.backbone, _policy_cfg(args), conditions, breakdown=args.breakdown)
    if args.json:
        print(json.dumps(counts, indent=1 if args.breakdown else None))
        return 0
    totals = {c: (sum(v.values()) if isinstance(v, dict) else v) for c, v in counts.items()}
    ref = totals.get("c0")
    print(f"{'condition':<12} {'trainable':>11} {'- c0':>8} {'paper':>11} {'vs paper':>9}")
    for c, n in totals.items():
        d = "" if ref is None else f"{n - ref:+,}"
        paper = PAPER_COUNTS.get(c) if args.backbone == "qwen3.5-0.8b" else None
        pv = "" if paper is None else f"{paper:,}"
        rel = "" if paper is None else f"{100 * (n - paper) / paper:+.2f}%"
        print(f"{c:<12} {n:>11,} {d:>8} {pv:>11} {rel:>9}")
        if args.breakdown:
            print("             " + ", ".join(f"{k} {v:,}" for k, v in counts[c].items()))
    return 0


def _natural(name: str):
    import re

    return [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", name)]


def _episode_groups(h5, path: Path) -> list[tuple[str, str]]:
    """(episode id, group path) of every episode: ``episodes/<id>`` (the agreed layout), or, when there
    is no ``episodes`` group, every top-level group holding ``images/`` (``demo_<N>`` caches)."""
    if "episodes" in h5:
        return [(eid, f"episodes/{eid}") for eid in sorted(h5["episodes"].keys(), key=_natural)]
    ids = [name for name in h5.keys() if hasattr(h5[name], "keys") and "images" in h5[name]]
    if not ids:
        raise InputError(
            f"{path}: no group 'episodes' and no top-level group with 'images' "
            "(expected episodes/<id>/images/{agentview,wrist} uint8 (T, H, W, 3))"
        )
    return [(eid, eid) for eid in sorted(ids, key=_natural)]


def cmd_vision_features(args) -> int:
    import h5py
    import numpy as np
    import torch

    from geocond.model.backbone import BackboneConfig, load_backbone
    from geocond.model.vision import VisionEncoder, encode_cameras

    torch.set_num_threads(args.threads)
    cache, out = Path(args.cache), Path(args.out)
    if not cache.is_file():
        raise InputError(f"--cache {cache}: no such file")
    if args.batch < 1:
        raise InputError(f"--batch {args.batch}: must be >= 1")
    backbone = load_backbone(BackboneConfig(source=args.backbone, dtype=args.dtype))
    from geocond.train.trainer import resolve_device

    device = resolve_device(args.device)
    backbone.visual.to(device)
    encoder = VisionEncoder(backbone, image_size=args.image_size, device=device)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    try:
        with h5py.File(cache, "r") as src, h5py.File(tmp, "w") as dst:
            groups = _episode_groups(src, cache)
            dst.attrs["backbone"] = args.backbone
            dst.attrs["vision_dim"] = encoder.dim
            dst.attrs["cameras"] = json.dumps(["agentview", "wrist"])
            dst.attrs["image_size"] = -1 if args.image_size is None else args.image_size
            dst.attrs["pooling"] = "mean of pre-merger vision-block states per image"
            grp = dst.create_group("episodes")
            for k, (eid, gpath) in enumerate(groups):
                t0 = time.time()
                frames = {}
                for cam in ("agentview", "wrist"):
                    key = f"{gpath}/images/{cam}"
                    if key not in src:
                        raise InputError(f"{cache}: dataset {key} missing (expected uint8 (T, H, W, 3))")
                    arr = src[key][()]
                    if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
                        raise InputError(f"{cache}: dataset {key} is {arr.dtype} {arr.shape}; expected uint8 (T, H, W, 3)")
                    frames[cam] = arr
                feats = encode_cameras(encoder, frames["agentview"], frames["wrist"], batch=args.batch)
                g = grp.create_group(eid)
                g.create_dataset("vision", data=feats)
                print(
                    f"vision-features: episode {eid} ({k + 1}/{len(groups)}): {len(feats)} steps, "
                    f"{time.time() - t0:.1f} s",
                    file=sys.stderr,
                    flush=True,
                )
        os.replace(tmp, out)
    except OSError as err:
        raise GeocondError(f"vision-features: {err}") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("params", help="trainable parameters per condition (meta device, no weights)")
    p.add_argument("--backbone", default="qwen3.5-0.8b", help="shipped architecture (qwen3.5-0.8b, tiny)")
    p.add_argument("--condition", action="append", help="only these conditions (repeatable)")
    p.add_argument("--json", action="store_true", help="print {condition: count} as JSON")
    p.add_argument("--breakdown", action="store_true", help="per-module counts")
    _policy_args(p)
    p.set_defaults(func=cmd_params)

    v = subparsers.add_parser("vision-features", help="frozen, mean-pooled vision features for every cached frame")
    v.add_argument("--cache", required=True, help="HDF5 with episodes/<id>/images/{agentview,wrist} uint8 (T,H,W,3) (or top-level <id>/images/...)")
    v.add_argument("--backbone", required=True, help="tiny | qwen3.5-0.8b (random) | checkpoint folder | cached repo id")
    v.add_argument("--out", required=True, help="HDF5 written with episodes/<id>/vision (T, 2*D_v) float32")
    v.add_argument("--batch", type=int, default=64, help="images per vision-tower call")
    v.add_argument("--image-size", type=int, default=None, help="square resize (multiple of 32); default: native, rounded")
    v.add_argument("--dtype", default="float32", choices=["float32", "bfloat16", "float16"])
    v.add_argument("--device", default="auto", help="auto (CUDA when available) or a torch device")
    v.add_argument("--threads", type=int, default=1)
    v.set_defaults(func=cmd_vision_features)
