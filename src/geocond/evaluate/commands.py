"""``geocond evaluate``: roll out one trained policy on one task's held-out initial states."""

from __future__ import annotations

import argparse
from pathlib import Path

SECTIONS = {"backbone", "sim"}


def register(subparsers) -> None:
    p = subparsers.add_parser("evaluate", help="closed-loop rollouts of one (condition, seed) policy on one task")
    p.add_argument("--adapter", required=True, help="a policy folder written by geocond train")
    p.add_argument("--manifest", required=True)
    p.add_argument("--task", type=int, required=True)
    p.add_argument("--seed", type=int, required=True, help="the training seed (also seeds the simulator)")
    p.add_argument("--experiment", choices=("main", "layout", "knockout"), default="main")
    p.add_argument("--shifts-cm", type=float, nargs="+", help="layout: object displacements")
    p.add_argument("--knockout", nargs="+", choices=("zero", "shuffle"), help="knockout: gate-input modes")
    p.add_argument("--episodes", type=int, default=None, help="use only the first N held-out initial states")
    p.add_argument("--settings", default="{}", help="JSON object with 'backbone' and 'sim' sections")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--device", default="auto", help="auto (CUDA when available) or a torch device")
    p.add_argument("--out", required=True, help="episode records (.jsonl)")
    p.set_defaults(func=run)


def episode_specs(args: argparse.Namespace, init_states: list[int]):
    from geocond.errors import InputError
    from geocond.evaluate.rollout import EpisodeSpec

    variants: list[dict] = [{}]
    if args.experiment == "layout":
        if not args.shifts_cm:
            raise InputError("evaluate --experiment layout: needs --shifts-cm")
        variants = [{"shift_cm": s} for s in args.shifts_cm]
    elif args.experiment == "knockout":
        if not args.knockout:
            raise InputError("evaluate --experiment knockout: needs --knockout")
        variants = [{"knockout": m} for m in args.knockout]
    return [
        EpisodeSpec(experiment=args.experiment, episode=int(s), seed=args.seed, **v)
        for v in variants
        for s in init_states
    ]


def run(args: argparse.Namespace) -> int:
    import torch

    from geocond.data.manifest import load_manifest
    from geocond.errors import InputError
    from geocond.evaluate.rollout import PolicyRunner, checkpoint_sha256, evaluate_cell
    from geocond.model.backbone import BackboneConfig, load_backbone
    from geocond.model.policy import GeocondPolicy
    from geocond.model.tokenizer import load_tokenizer
    from geocond.model.vision import VisionEncoder
    from geocond.settings import dataclass_from_dict, parse_settings
    from geocond.sim.env import LiberoTaskEnv, SimConfig
    from geocond.train.trainer import resolve_device

    torch.set_num_threads(args.threads)
    settings = parse_settings(args.settings, SECTIONS)
    backbone_cfg = dataclass_from_dict(BackboneConfig, settings.get("backbone"), "settings.backbone")
    sim_cfg = dataclass_from_dict(SimConfig, settings.get("sim"), "settings.sim")
    manifest = load_manifest(args.manifest)
    task_entry = manifest["tasks"].get(str(args.task))
    if task_entry is None:
        raise InputError(f"{args.manifest}: field 'tasks' has no task {args.task} (has {sorted(manifest['tasks'])})")
    init_states = task_entry["heldout_init_states"][: args.episodes]
    backbone = load_backbone(backbone_cfg)
    policy = GeocondPolicy.from_pretrained(args.adapter, backbone_cfg, backbone=backbone)
    device = resolve_device(args.device)
    policy.to(device)
    backbone.visual.to(device)
    runner = PolicyRunner(policy, load_tokenizer(backbone), VisionEncoder(backbone, device=device))
    key = {
        "condition": policy.config.condition,
        "task": args.task,
        "checkpoint_sha256": checkpoint_sha256(Path(args.adapter)),
    }
    specs = episode_specs(args, init_states)
    with LiberoTaskEnv(args.task, sim_cfg) as env:
        evaluate_cell(env, runner, specs, key, Path(args.out))
    return 0
