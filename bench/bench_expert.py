"""Success of the scripted expert per task over the benchmark's initial states (no cameras).

    python bench/bench_expert.py --tasks 0 4 8 --states 50

Each episode uses the seed ``geocond demos`` uses for that state (seed = init-state id) and the
default 220-step limit; prints successes, attempts and the mean/max steps of the successes.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 4, 8])
    ap.add_argument("--states", type=int, default=50, help="initial states 0..N-1 per task")
    args = ap.parse_args()

    from geocond.data.expert import run_expert
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    print(f"{'task':>4} {'success':>9} {'mean steps':>11} {'max steps':>10} {'wall s':>7}")
    for task in args.tasks:
        t0 = time.perf_counter()
        with LiberoTaskEnv(task, SimConfig(cameras=())) as env:
            states = range(min(args.states, env.n_init_states))
            runs = [run_expert(env, i, seed=i) for i in states]
        steps = [r.steps for r in runs if r.success]
        print(f"{task:>4} {len(steps):>4}/{len(runs):<4} {np.mean(steps) if steps else float('nan'):>11.1f} "
              f"{max(steps) if steps else 0:>10} {time.perf_counter() - t0:>7.0f}", flush=True)


if __name__ == "__main__":
    main()
