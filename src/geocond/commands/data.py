"""CLI: ``geocond demos``, ``geocond manifest make|verify|lock``, ``geocond cache``."""

from __future__ import annotations

import sys


def _demos(args) -> int:
    from geocond.data.expert import collect_demos
    from geocond.files import check_output_file

    check_output_file(args.out)

    ok, attempts = collect_demos(args.task, args.n, args.out, camera_size=args.camera_size,
                                 seed=args.seed, max_steps=args.max_steps, layout=args.layout)
    print(f"success {ok}/{attempts}")
    return 0


def _manifest_make(args) -> int:
    from geocond.data.manifest import check_demo_lock, make_manifest
    from geocond.files import check_output_file

    check_output_file(args.out)

    if args.lock:
        state = check_demo_lock(args.lock, args.demos, create=True)
        if state == "created":
            print(f"first verification of these demo files: pinned them in {args.lock}; commit it and "
                  "share it, later runs check the files against it", file=sys.stderr)
    m = make_manifest(args.demos, args.n_train, args.n_heldout, args.seed, out=args.out)
    for t, e in m["tasks"].items():
        print(f"task {t}: {len(e['train_demos'])} training demos, "
              f"held-out init states {e['heldout_init_states']}", file=sys.stderr)
    print(f"wrote {args.out}")
    return 0


def _manifest_verify(args) -> int:
    from geocond.data.manifest import verify_manifest

    verify_manifest(args.manifest, root=args.root)
    print("manifest ok")
    return 0


def _manifest_lock(args) -> int:
    from geocond.data.manifest import check_demo_lock, write_demo_lock
    from geocond.files import check_output_file

    check_output_file(args.lock, "--lock")

    if args.update:
        write_demo_lock(args.lock, args.demos)
        print(f"pinned {len(args.demos)} demo files in {args.lock}")
    else:
        print(f"{check_demo_lock(args.lock, args.demos, create=True)}: {len(args.demos)} demo files, {args.lock}")
    return 0


def _cache(args) -> int:
    from geocond.data.cache import build_cache
    from geocond.files import check_output_file
    from geocond.settings import RunSettings, parse_settings

    sim = RunSettings(parse_settings(args.settings, {"sim"})).sim()
    check_output_file(args.out)
    out = build_cache(args.demos, args.manifest, args.task, args.out, sim=sim)
    print(f"wrote {out}")
    return 0


def register(subparsers) -> None:
    from geocond.data.hdf5 import DEMO_LAYOUTS
    from geocond.settings import seed_value

    p = subparsers.add_parser("demos", help="write N successful scripted-expert demos (LIBERO HDF5 layout)")
    p.add_argument("--task", type=int, required=True, help="LIBERO-Spatial task index (0-9)")
    p.add_argument("--n", type=int, required=True, help="number of successful demos to keep")
    p.add_argument("--out", required=True, help="output .hdf5")
    p.add_argument("--camera-size", type=int, default=128, help="stored image size (0: no images)")
    p.add_argument("--seed", type=seed_value, default=0, help="episode seed = SEED + init state id")
    p.add_argument("--max-steps", type=int, default=220)
    p.add_argument("--layout", choices=DEMO_LAYOUTS, default="geocond",
                   help="official: as LIBERO's released files (no geocond attrs, no init_state_id; the scene "
                        "is rebuilt from model_file); name such a file <task name>_demo.hdf5 as LIBERO does")
    p.set_defaults(func=_demos)

    m = subparsers.add_parser("manifest", help="make or verify the split manifest")
    ms = m.add_subparsers(dest="manifest_command", required=True)
    mk = ms.add_parser("make", help="choose training demos and held-out initial states per task")
    mk.add_argument("--demos", nargs="+", required=True, help="demonstration files, one per task")
    mk.add_argument("--n-train", type=int, required=True)
    mk.add_argument("--n-heldout", type=int, required=True)
    mk.add_argument("--seed", type=seed_value, required=True)
    mk.add_argument("--out", required=True)
    mk.add_argument("--lock", default=None, metavar="LOCK",
                    help="demo lock file: check the demos against it first (written if absent)")
    mk.set_defaults(func=_manifest_make)
    vf = ms.add_parser("verify", help="check every listed file's SHA-256; exit 2 on any difference")
    vf.add_argument("manifest")
    vf.add_argument("--root", default=None, help="folder that relative paths are relative to (default: cwd)")
    vf.set_defaults(func=_manifest_verify)
    lk = ms.add_parser("lock", help="check demo files against a lock file (written if absent); --update re-pins them")
    lk.add_argument("--demos", nargs="+", required=True, help="every demonstration file of the data set")
    lk.add_argument("--lock", required=True, help="lock file (e.g. config/official-demos.lock.json)")
    lk.add_argument("--update", action="store_true", help="accept the files as they are now (a deliberate change)")
    lk.set_defaults(func=_manifest_lock)

    c = subparsers.add_parser("cache", help="replay training demos into a per-frame feature/image cache")
    c.add_argument("--demos", default=None, help="the task's demonstration file (default: the manifest's file for --task)")
    c.add_argument("--manifest", required=True)
    c.add_argument("--task", type=int, required=True)
    c.add_argument("--out", required=True)
    c.add_argument("--settings", default="{}",
                   help='JSON object {"sim": {...}}: the SimConfig the rollouts use (the same images)')
    c.set_defaults(func=_cache)
