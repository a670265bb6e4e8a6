"""``geocond train``: one (condition, seed) policy from the cached training demonstrations."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

SECTIONS = {"backbone", "policy", "train"}


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="behaviour-clone one (condition, seed) policy")
    p.add_argument("--condition", required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--manifest", required=True, help="split manifest; verified before training")
    p.add_argument("--cache", nargs="+", required=True, help="per-task frame caches (geocond cache)")
    p.add_argument("--vision", nargs="+", required=True, help="per-task vision features (geocond vision-features), same order")
    p.add_argument("--settings", default="{}", help="JSON object with 'backbone', 'policy', 'train' sections")
    p.add_argument("--out", required=True, help="output folder: adapter/, summary.json, curve.tsv, checkpoint.pt")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from geocond.data.manifest import verify_manifest
    from geocond.model.backbone import BackboneConfig, load_backbone
    from geocond.model.policy import GeocondPolicy, PolicyConfig
    from geocond.model.tokenizer import load_tokenizer
    from geocond.settings import dataclass_from_dict, parse_settings
    from geocond.train.data import load_training_episodes
    from geocond.train.trainer import TrainConfig, train_policy, write_outputs

    settings = parse_settings(args.settings, SECTIONS)
    backbone_cfg = dataclass_from_dict(BackboneConfig, settings.get("backbone"), "settings.backbone")
    train_cfg = dataclass_from_dict(TrainConfig, settings.get("train"), "settings.train")
    policy_values = {**settings.get("policy", {}), "condition": args.condition, "seed": args.seed}
    verify_manifest(args.manifest)
    torch.set_num_threads(train_cfg.threads)
    episodes = load_training_episodes(args.cache, args.vision)
    out = Path(args.out)
    # The policy's input widths follow the data it is trained on.
    policy_values.setdefault("proprio_dim", int(episodes[0].proprio.shape[1]))
    policy_values.setdefault("vision_dim", int(episodes[0].vision.shape[1]) // policy_values.get("num_cameras", PolicyConfig.num_cameras))
    policy_cfg = dataclass_from_dict(PolicyConfig, policy_values, "settings.policy")
    backbone = load_backbone(backbone_cfg)
    policy = GeocondPolicy(policy_cfg, backbone)
    tokenizer = load_tokenizer(backbone)
    result = train_policy(policy, episodes, tokenizer, train_cfg, args.seed, out)
    write_outputs(result, policy, out / "adapter", out / "summary.json", out / "curve.tsv")
    s = result.summary
    print(json.dumps({k: s[k] for k in ("condition", "seed", "steps", "final_l1", "converged", "trainable_parameters")}))
    return 0
