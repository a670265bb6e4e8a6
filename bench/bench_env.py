"""Environment step time, physics only vs rendering both cameras with several render settings,
and the rendered / physics-only ratio, all from one run:

    python bench/bench_env.py --task 0 --sizes 32 128 --image-diff

Other processes distort CPU timings, so the settings are timed *interleaved*: per image size,
every setting has its own environment, all built up front and reset alike, and each round runs
``--block`` steps of every setting in turn (a physics-only environment included), ``--rounds``
times. A load
change then hits all settings alike and the ratio to the physics-only step, measured in the same
rounds, stays comparable. All environments execute the same pseudo-random actions (rendering does
not touch the physics, so they visit the same states). Threads are pinned to one.

``--image-diff`` also reports what each setting changes in the images: the mean absolute
grey-level difference (0-255, grey = mean of RGB) to the full-mesh rendering, per camera, over
every 6th frame of two scripted-expert episodes (init states 0 and 1).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time

import numpy as np

# name -> SimConfig fields (the rest at their defaults)
SETTINGS = {
    "MuJoCo defaults: MSAA, reflections, full meshes": dict(multisample=True, reflections=True,
                                                            render_max_faces=None, view_cull=False),
    "full meshes": dict(render_max_faces=None, view_cull=False),
    "full meshes + view cull": dict(render_max_faces=None),
    "decimated 5000 (before)": dict(render_max_faces=5000, view_cull=False),
    "decimated 5000 + view cull": dict(render_max_faces=5000),
    "decimated 3000 + view cull": dict(render_max_faces=3000),
    "decimated 2000 + view cull": dict(render_max_faces=2000),
}
REFERENCE = "full meshes"  # what --image-diff compares with


def _config(size: int, fields: dict):
    from geocond.sim.configuration import SimConfig

    return SimConfig(camera_size=size, **fields)


def _is_default(cfg) -> bool:
    from geocond.sim.configuration import SimConfig

    return dataclasses.replace(cfg, camera_size=SimConfig().camera_size) == SimConfig()


def time_settings(task: int, sizes, rounds: int, block: int, warmup: int) -> list[dict]:
    """One group of interleaved settings per image size, each with its own physics-only baseline."""
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (warmup + rounds * block, 7))
    rows = []
    for size in sizes:
        configs = {"physics only": SimConfig(cameras=())}
        configs.update({name: _config(size, fields) for name, fields in SETTINGS.items()})
        envs, times = {}, {name: [] for name in configs}
        try:
            for name, cfg in configs.items():
                envs[name] = LiberoTaskEnv(task, cfg)
                envs[name].reset(0, 0)
                for a in actions[:warmup]:
                    envs[name].step(a)
            for r in range(rounds):
                chunk = actions[warmup + r * block: warmup + (r + 1) * block]
                for name, env in envs.items():
                    for a in chunk:
                        t0 = time.perf_counter()
                        env.step(a)
                        times[name].append(time.perf_counter() - t0)
        finally:
            for env in envs.values():
                env.close()
        physics = statistics.median(times["physics only"])
        rows += [{"setting": name, "size": 0 if name == "physics only" else size,
                  "default": name != "physics only" and _is_default(configs[name]),
                  "median_ms": 1e3 * statistics.median(t), "mean_ms": 1e3 * statistics.fmean(t),
                  "ratio": statistics.median(t) / physics} for name, t in times.items()]
    return rows


def image_differences(task: int, sizes) -> list[dict]:
    from geocond.data.expert import run_expert
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    with LiberoTaskEnv(task, SimConfig(cameras=())) as env:
        states = [s for ep in (0, 1) for s in run_expert(env, ep, seed=ep).states[::6]]
    rows = []
    for size in sizes:
        frames = {}
        for name, fields in SETTINGS.items():
            with LiberoTaskEnv(task, _config(size, fields)) as env:
                env.reset(0, 0)
                frames[name] = [env.set_state(s).images for s in states]
        for name in SETTINGS:
            for cam in ("agentview", "wrist"):
                diffs = [np.abs(a[cam].astype(float).mean(-1) - b[cam].astype(float).mean(-1)).mean()
                         for a, b in zip(frames[name], frames[REFERENCE])]
                rows.append({"setting": name, "size": size, "camera": cam, "frames": len(states),
                             "mean_abs_grey_diff": float(np.mean(diffs)), "worst_frame": float(np.max(diffs))})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--sizes", type=int, nargs="+", default=[32, 128])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--block", type=int, default=10, help="steps of one setting per round")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--image-diff", action="store_true", help="also measure what each setting changes in the images")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)

    import torch  # LIBERO imports it; one thread so that timings are comparable

    torch.set_num_threads(1)
    load = os.getloadavg()
    rows = time_settings(args.task, args.sizes, args.rounds, args.block, args.warmup)
    print(f"task {args.task}, both cameras, {args.rounds} rounds x {args.block} steps per setting, interleaved; "
          f"load average {load[0]:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    print(f"{'setting':50s} {'size':>4s} {'median ms':>10s} {'mean ms':>8s} {'x physics':>9s}")
    for r in rows:
        name = r["setting"] + (" = default" if r["default"] else "")
        print(f"{name:50s} {r['size']:4d} {r['median_ms']:10.1f} {r['mean_ms']:8.1f} {r['ratio']:9.2f}")
    diffs = []
    if args.image_diff:
        diffs = image_differences(args.task, args.sizes)
        print(f"\nmean |grey-level difference| to '{REFERENCE}' (0-255), {diffs[0]['frames']} expert frames "
              "(worst frame in brackets)")
        print(f"{'setting':50s} {'size':>4s} {'agentview':>14s} {'wrist':>14s}")
        for i in range(0, len(diffs), 2):
            a, w = diffs[i], diffs[i + 1]
            print(f"{a['setting']:50s} {a['size']:4d} {a['mean_abs_grey_diff']:7.2f} ({a['worst_frame']:4.1f}) "
                  f"{w['mean_abs_grey_diff']:7.2f} ({w['worst_frame']:4.1f})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"task": args.task, "load_average": load, "timings": rows, "image_diffs": diffs}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
