"""Environment steps per second: physics only vs rendering (MuJoCo defaults: MSAA + reflections)
vs rendering without MSAA/reflections, with full and with decimated visual meshes
(``render_max_faces``), per camera size. All numbers come from one run; the last column is the
rendered step over the physics-only step.

    python bench/bench_env.py --task 0 --steps 50 --sizes 64 128

Run it on a quiet machine (it is CPU-bound; other processes distort it). Each setting gets a
fresh environment, one reset and ``--warmup`` untimed steps, then ``--steps`` timed steps of a
fixed pseudo-random action sequence; the median and mean per-step times are reported.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np


def bench_setting(task: int, steps: int, warmup: int, **cfg_kwargs) -> dict:
    from geocond.sim.env import LiberoTaskEnv, SimConfig

    env = LiberoTaskEnv(task, SimConfig(**cfg_kwargs))
    try:
        t0 = time.perf_counter()
        env.reset(0, 0)
        reset_s = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        acts = rng.uniform(-0.3, 0.3, (warmup + steps, 7))
        times = []
        for i, a in enumerate(acts):
            t0 = time.perf_counter()
            env.step(a)
            if i >= warmup:
                times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        env.reset(1, 0)
        reset2_s = time.perf_counter() - t0
    finally:
        env.close()
    med = statistics.median(times)
    return {"median_ms": 1e3 * med, "mean_ms": 1e3 * statistics.fmean(times), "steps_per_s": 1.0 / med,
            "first_reset_s": reset_s, "reset_s": reset2_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)

    import torch  # noqa: F401  (LIBERO imports it; pin threads so timings are comparable)

    torch.set_num_threads(1)
    rows = []
    phys = bench_setting(args.task, args.steps, args.warmup, cameras=())
    rows.append({"setting": "physics only", "size": 0, **phys})
    for size in args.sizes:
        for name, kw in (
            ("render default (MSAA+reflections)", dict(multisample=True, reflections=True, render_max_faces=None)),
            ("render no MSAA/reflections", dict(multisample=False, reflections=False, render_max_faces=None)),
            ("render no MSAA/reflections/shadows", dict(multisample=False, reflections=False, shadows=False,
                                                        render_max_faces=None)),
            ("render decimated (geocond default)", dict(multisample=False, reflections=False)),
        ):
            r = bench_setting(args.task, args.steps, args.warmup, camera_size=size, **kw)
            rows.append({"setting": name, "size": size, **r})
    print(f"task {args.task}, {args.steps} timed steps, both cameras")
    print(f"{'setting':38s} {'size':>4s} {'median ms':>10s} {'steps/s':>8s} {'x physics':>9s} {'reset s':>8s}")
    for r in rows:
        print(f"{r['setting']:38s} {r['size']:4d} {r['median_ms']:10.1f} {r['steps_per_s']:8.1f} "
              f"{r['median_ms'] / phys['median_ms']:9.2f} {r['reset_s']:8.2f}")
    for size in args.sizes:
        d = next(r for r in rows if r["size"] == size and "default" in r["setting"])
        n = next(r for r in rows if r["size"] == size and r["setting"] == "render no MSAA/reflections")
        g = next(r for r in rows if r["size"] == size and r["setting"].startswith("render decimated"))
        print(f"size {size}: default / no-MSAA-reflections = {d['median_ms'] / n['median_ms']:.2f}x; "
              f"full meshes / decimated = {n['median_ms'] / g['median_ms']:.2f}x; "
              f"decimated rendered step / physics-only step = {g['median_ms'] / phys['median_ms']:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"task": args.task, "steps": args.steps, "rows": rows}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
