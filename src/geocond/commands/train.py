"""``geocond train``: one registered policy (a condition, or a frame-diagnostic state policy)."""

from __future__ import annotations

import argparse
import json
import os

from geocond.files import cache_folder
from geocond.settings import add_run_options, seed_value


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="behaviour-clone one policy of geocond.policies.POLICIES")
    p.add_argument("--policy", required=True, help="a condition (c0, c1, ...) or a state policy (state-abs, ...)")
    p.add_argument("--seed", type=seed_value, required=True)
    p.add_argument("--cache", nargs="+", required=True, help="per-task frame caches (geocond cache)")
    p.add_argument("--vision", nargs="+", default=None, help="per-task vision features, same order (conditions only)")
    add_run_options(p, ("backbone", "policy", "train"), "output folder: policy/, summary.json, curve.tsv, checkpoint.pt",
                    manifest="split manifest; verified before training")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # A compiled run's kernels (train.compile) go to geocond's cache folder unless the user names
    # another; set before transformers' import, which fixes inductor's cache folder.
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(cache_folder("inductor")))
    from geocond.settings import resolve_device, run_settings
    from geocond.train.resume import training_lock
    from geocond.train.run import train_registered_policy

    with training_lock(args.out):
        s = train_registered_policy(args.policy, args.seed, args.manifest, args.cache, args.vision,
                                    run_settings(args), resolve_device(args.device), args.out)
    print(json.dumps({k: s[k] for k in ("policy", "seed", "steps", "final_l1", "converged", "trainable_parameters")}))
    return 0
