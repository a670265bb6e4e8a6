"""``geocond train-state`` and ``geocond evaluate-frame``: the frame diagnostic (Sec. 3.3).

``train-state --policy NAME --cache CACHE.h5 --seed S --settings JSON --out DIR`` trains one state
policy of :data:`geocond.diagnostics.state_policies.STATE_POLICIES` on the cached demonstrations
of one task (``geocond cache``) and writes ``DIR/adapter`` (the saved policy), ``DIR/summary.json``
and ``DIR/curve.tsv``; ``DIR`` also holds the resumable ``checkpoint.pt``.

``evaluate-frame --policy NAME --adapter DIR --manifest M --task 0 --angles 0 45 90 --n-states N
--settings JSON --out FILE.jsonl`` rolls the saved policy out from the first N *training*
initial states of the task (the manifest's ``train_init_states``, sorted, unique) at every angle,
with ``FrameRelabel`` applied to what the policy sees, and writes one episode record per rollout
(``experiment: "frame"``, ``condition: NAME``, ``seed``, ``task``, ``episode``, ``angle_deg``).
Where the manifest does not know the training demos' initial states (official LIBERO files), the
first N benchmark initial states that are not held out are used instead, and the records say so
(``init_states_from``). ``--seed`` defaults to the seed the policy was initialised (trained) with;
it also seeds the simulator's resets.

``--settings`` is one JSON object; sections: ``backbone`` (BackboneConfig), ``train``
(TrainConfig), ``policy`` (extra fields of the model's config), ``chunk`` (actions per step,
default 8) for ``train-state``; ``backbone`` and ``sim`` (SimConfig; ``cameras`` must be empty and
defaults to empty: state policies render nothing) for ``evaluate-frame``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

TRAIN_SECTIONS = {"backbone", "train", "policy", "chunk"}
EVAL_SECTIONS = {"backbone", "sim"}


def register(subparsers) -> None:
    # No choices= from the registry here: building the parser must not import torch.
    names = "state-abs, state-rel, state-abs-mlp (geocond.diagnostics.state_policies.STATE_POLICIES)"
    p = subparsers.add_parser("train-state", help="frame diagnostic: train one state-only policy (Sec. 3.3)")
    p.add_argument("--policy", required=True, help=names)
    p.add_argument("--cache", required=True, help="the task's frame cache (geocond cache)")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--settings", default="{}", help="JSON object with 'backbone', 'train', 'policy', 'chunk'")
    p.add_argument("--out", required=True, help="output folder: adapter/, summary.json, curve.tsv, checkpoint.pt")
    p.set_defaults(func=run_train)

    e = subparsers.add_parser("evaluate-frame", help="frame diagnostic: roll a state policy out under frame relabeling")
    e.add_argument("--policy", required=True, help=names)
    e.add_argument("--adapter", required=True, help="the saved policy (train-state's DIR/adapter)")
    e.add_argument("--manifest", required=True)
    e.add_argument("--task", type=int, default=0)
    e.add_argument("--angles", type=float, nargs="+", default=[0.0, 45.0, 90.0])
    e.add_argument("--n-states", type=int, default=10, help="training initial states per angle")
    e.add_argument("--seed", type=int, default=None, help="record/simulator seed (default: the policy's seed)")
    e.add_argument("--settings", default="{}", help="JSON object with 'backbone' and 'sim'")
    e.add_argument("--threads", type=int, default=1)
    e.add_argument("--out", required=True, help="episode records (.jsonl)")
    e.set_defaults(func=run_evaluate)


def _angle(a: float):
    return int(a) if float(a).is_integer() else float(a)


def training_init_states(manifest: dict, task: int, n: int) -> tuple[list[int], str]:
    """The first ``n`` training initial states of ``task`` and where they come from."""
    from geocond.data.manifest import training_split
    from geocond.errors import InputError

    if n < 1:
        raise InputError(f"--n-states {n}: must be >= 1")
    split = training_split(manifest, task)
    known = sorted({int(i) for i in split.get("train_init_states", []) if i is not None})
    if known and len(known) == len(split.get("train_init_states", [])):
        if len(known) < n:
            raise InputError(
                f"manifest: task {task} has {len(known)} training initial states ({known}); --n-states asks for {n}"
            )
        return known[:n], "train_init_states"
    heldout = {int(i) for i in split.get("heldout_init_states", [])}
    candidates = [i for i in range(int(split.get("n_init_states", 50))) if i not in heldout]
    if len(candidates) < n:
        raise InputError(f"manifest: task {task} has {len(candidates)} non-held-out initial states; --n-states asks for {n}")
    return candidates[:n], "non_heldout_benchmark_states"


def run_train(args: argparse.Namespace) -> int:
    import torch

    from geocond.data.cache import load_cache
    from geocond.diagnostics.state_policies import build_state_policy, get_state_policy, state_training_episodes
    from geocond.errors import InputError
    from geocond.model.backbone import BackboneConfig
    from geocond.settings import dataclass_from_dict, parse_settings
    from geocond.train.trainer import TrainConfig, train_policy, write_outputs

    settings = parse_settings(args.settings, TRAIN_SECTIONS)
    spec = get_state_policy(args.policy)
    backbone_cfg = dataclass_from_dict(BackboneConfig, settings.get("backbone"), "settings.backbone")
    train_cfg = dataclass_from_dict(TrainConfig, settings.get("train"), "settings.train")
    chunk = settings.get("chunk", 8)
    if not isinstance(chunk, int) or chunk < 1:
        raise InputError(f"settings.chunk: expected an integer >= 1, got {chunk!r}")
    overrides = settings.get("policy") or {}
    if not isinstance(overrides, dict):
        raise InputError("settings.policy: expected an object")
    torch.set_num_threads(train_cfg.threads)
    cached = load_cache(args.cache, images=False)
    if not cached:
        raise InputError(f"{args.cache}: no demonstrations")
    episodes = state_training_episodes(cached, spec)
    policy = build_state_policy(spec.name, backbone_cfg, seed=args.seed, chunk=chunk, overrides=overrides)
    out = Path(args.out)
    result = train_policy(policy, episodes, policy.tokenizer, train_cfg, args.seed, out)
    result.summary.update(
        condition=spec.name, host_condition=policy.config.condition, experiment="frame",
        state=spec.state_name, state_dim=spec.state.dim, action_frame=spec.action_frame_name,
        model=spec.model_name, cache=str(args.cache), tasks=sorted({e.task for e in episodes}),
    )
    write_outputs(result, policy, out / "adapter", out / "summary.json", out / "curve.tsv")
    s = result.summary
    print(json.dumps({k: s[k] for k in ("condition", "seed", "steps", "final_l1", "converged", "trainable_parameters")}))
    return 0


def sim_config(values, where: str = "settings.sim"):
    """SimConfig for state-policy rollouts: ``cameras`` defaults to none and must stay empty."""
    from geocond.errors import InputError
    from geocond.settings import dataclass_from_dict
    from geocond.sim.env import SimConfig

    values = dict(values or {})
    values.setdefault("cameras", [])
    if values["cameras"]:
        raise InputError(f"{where}: key 'cameras' must be [] for state-only policies (they render nothing); got {values['cameras']!r}")
    return dataclass_from_dict(SimConfig, values, where)


def run_evaluate(args: argparse.Namespace) -> int:
    import torch

    from geocond.data.manifest import load_manifest
    from geocond.diagnostics.state_policies import StatePolicyRunner, get_state_policy, load_state_policy, read_marker
    from geocond.errors import InputError
    from geocond.evaluate.rollout import EpisodeSpec, checkpoint_sha256, evaluate_cell
    from geocond.model.backbone import BackboneConfig
    from geocond.settings import dataclass_from_dict, parse_settings
    from geocond.sim.env import LiberoTaskEnv

    torch.set_num_threads(args.threads)
    get_state_policy(args.policy)
    settings = parse_settings(args.settings, EVAL_SECTIONS)
    backbone_cfg = dataclass_from_dict(BackboneConfig, settings.get("backbone"), "settings.backbone")
    sim_cfg = sim_config(settings.get("sim"))
    adapter = Path(args.adapter)
    spec = read_marker(adapter)
    if spec.name != args.policy:
        raise InputError(f"{adapter}: holds state policy {spec.name!r}, --policy is {args.policy!r}")
    manifest = load_manifest(args.manifest)
    states, source = training_init_states(manifest, args.task, args.n_states)
    policy = load_state_policy(adapter, backbone_cfg)
    seed = int(policy.config.seed) if args.seed is None else int(args.seed)
    runner = StatePolicyRunner(policy)
    key = {
        "condition": spec.name,
        "task": int(args.task),
        "checkpoint_sha256": checkpoint_sha256(adapter),
        "init_states_from": source,
    }
    specs = [EpisodeSpec(experiment="frame", episode=int(s), seed=seed, angle_deg=_angle(a))
             for a in args.angles for s in states]
    print(f"[evaluate-frame] {spec.name}: task {args.task}, states {states} ({source}), angles "
          f"{[_angle(a) for a in args.angles]}, seed {seed}", file=sys.stderr, flush=True)
    with LiberoTaskEnv(args.task, sim_cfg) as env:
        evaluate_cell(env, runner, specs, key, Path(args.out))
    return 0
