"""Per-step cost of the online features: constant in t (O(1) per step).

    python bench/bench_features.py [--steps 220] [--repeats 5] [--interval 8]

Runs ``OnlineFeatures(interval=n).update`` (the families at a query, which read the n frames
since the previous one) at every step of an episode of random poses and prints the median time
of one step near t = 10 and near t = 200, their ratio (about 1 when a step costs O(1) in t), and,
for contrast, the time of recomputing every family over the whole episode so far at t = 200
(``compute_features`` on 201 frames), which is what an O(t) online path would pay per step. (A
rollout calls ``update`` only at its queries and ``append`` at the frames in between.)
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from geocond.features import OnlineFeatures, compute_features


def random_episode(rng, T):
    poses = np.zeros((T, 21))
    for o in (0, 7, 14):
        poses[:, o:o + 3] = np.cumsum(rng.normal(scale=0.01, size=(T, 3)), axis=0)
        q = rng.normal(size=(T, 4))
        poses[:, o + 3:o + 7] = q / np.linalg.norm(q, axis=1, keepdims=True)
    cmd = np.where(np.arange(T) % 40 < 20, -1.0, 1.0)
    return poses, cmd


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=220)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--interval", type=int, default=8, help="control steps between queries (open_loop_steps)")
    args = ap.parse_args()
    poses, cmd = random_episode(np.random.default_rng(0), args.steps)
    per_step = np.zeros((args.repeats, args.steps))
    for r in range(args.repeats):
        online = OnlineFeatures(interval=args.interval)
        for t in range(args.steps):
            t0 = time.perf_counter()
            online.update(poses[t], cmd[t])
            per_step[r, t] = time.perf_counter() - t0
    early = statistics.median(per_step[:, 5:15].ravel())
    late = statistics.median(per_step[:, 195:205].ravel())
    recompute = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        compute_features(poses[:201], cmd[:201], interval=args.interval)
        recompute.append(time.perf_counter() - t0)
    full = statistics.median(recompute)
    print(f"online step, t = 5..14:    {early * 1e6:8.1f} us")
    print(f"online step, t = 195..204: {late * 1e6:8.1f} us   (ratio late / early = {late / early:.2f})")
    print(f"recompute all 201 frames:  {full * 1e6:8.1f} us   ({full / late:.0f}x an online step)")


if __name__ == "__main__":
    main()
