"""``geocond params``, ``geocond vision-features`` and ``geocond checkpoint``."""

from __future__ import annotations

import argparse
import json

from geocond.errors import InputError
from geocond.files import check_output_file, check_output_folder
from geocond.settings import add_run_options, seed_value


def _policy_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--proprio-dim", type=int, default=None, help="GeocondConfig.proprio_dim (default 8)")
    p.add_argument("--prev-action-steps", type=int, default=None, help="GeocondConfig.prev_action_steps (default 1)")
    p.add_argument("--lora-targets", default=None, help="comma-separated LoRA target module names")
    p.add_argument("--no-input-bias", action="store_true", help="input projection without bias")


def _policy_cfg(args):
    from geocond.model.configuration_geocond import GeocondConfig

    kw = {}
    if args.proprio_dim is not None:
        kw["proprio_dim"] = args.proprio_dim
    if args.prev_action_steps is not None:
        kw["prev_action_steps"] = args.prev_action_steps
    if args.lora_targets:
        kw["lora_targets"] = tuple(t.strip() for t in args.lora_targets.split(",") if t.strip())
    if args.no_input_bias:
        kw["input_proj_bias"] = False
    return GeocondConfig(**kw)


def cmd_params(args) -> int:
    import torch

    from geocond.conditions import CONDITIONS
    from geocond.model.configuration_backbone import ARCHITECTURES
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


def cmd_vision_features(args) -> int:
    from geocond.model.backbone import load_backbone
    from geocond.model.vision import VisionEncoder, write_vision_features
    from geocond.settings import resolve_device, run_settings

    settings = run_settings(args)
    if args.batch < 1:
        raise InputError(f"--batch {args.batch}: must be >= 1")
    check_output_file(args.out)
    backbone = load_backbone(settings.backbone())
    device = resolve_device(args.device)
    backbone.visual.to(device)
    encoder = VisionEncoder(backbone, image_size=args.image_size, device=device)
    write_vision_features(args.cache, encoder, args.out, batch=args.batch)
    return 0


def cmd_checkpoint(args) -> int:
    import torch

    from geocond.model.random_checkpoint import write_random_checkpoint

    torch.set_num_threads(max(1, args.threads))
    check_output_folder(args.out)
    write_random_checkpoint(args.arch, args.out, seed=args.seed, dtype=args.dtype, tokenizer_vocab=args.tokenizer_vocab)
    print(f"wrote {args.out}")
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
    v.add_argument("--batch", type=int, default=64, help="images per vision-tower call")
    v.add_argument("--image-size", type=int, default=None, help="square resize (multiple of 32); default: native, rounded")
    add_run_options(v, ("backbone",), "HDF5 written with episodes/<id>/vision (T, 2*D_v) float32")
    v.set_defaults(func=cmd_vision_features)

    c = subparsers.add_parser("checkpoint", help="write a local checkpoint folder of a shipped architecture with "
                              "random weights (config.json, safetensors, tokenizer), laid out as a download")
    c.add_argument("--arch", default="qwen3.5-0.8b", help="shipped architecture (qwen3.5-0.8b, tiny)")
    c.add_argument("--out", required=True, help="checkpoint folder to create (must not exist)")
    c.add_argument("--seed", type=seed_value, default=0, help="random-init seed")
    c.add_argument("--dtype", default="bfloat16", help="weight dtype: bfloat16 (the paper profile's), float32, float16")
    c.add_argument("--tokenizer-vocab", type=int, default=4096,
                   help="largest tokenizer vocabulary (capped at the config's vocab_size)")
    c.add_argument("--threads", type=int, default=1, help="torch threads")
    c.set_defaults(func=cmd_checkpoint)
