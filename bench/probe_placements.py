"""How many initial states get a clean layout placement, per task and shift, with the diagonals
alone and with every direction :func:`geocond.sim.displace.directions` tries:

    OMP_NUM_THREADS=1 python bench/probe_placements.py --tasks 0 4 --shifts 5 10

Each initial state is reset (seed 0, cameras off) and displaced exactly as the layout diagnostic
does (:func:`geocond.sim.displace.displace_object` with the state's own index as the episode). The
diagonals are the first four directions tried, so "diagonals" counts the placements made within
four attempts, the same placements as when only the diagonals were tried. ``--states`` limits the
initial states (default: all of the task's, 50 in LIBERO-Spatial); ``--manifest`` takes a split
manifest's held-out states instead. ``--json`` writes every state's attempts and direction.
``--even N`` probes the room an object has instead: N evenly spaced directions (0, 360/N, ...
degrees, from the episode's index on) replace the layout's order, e.g. task 4's drawer:

    OMP_NUM_THREADS=1 python bench/probe_placements.py --tasks 4 --shifts 6 7 8 --even 36
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from geocond.sim import displace
from geocond.sim.configuration import SimConfig
from geocond.sim.displace import DIAGONALS, directions, displace_object
from geocond.sim.env import LiberoTaskEnv


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 4])
    ap.add_argument("--shifts", type=float, nargs="+", default=[5.0, 10.0])
    ap.add_argument("--states", type=int, nargs="*", default=None)
    ap.add_argument("--manifest", default=None, help="split manifest: probe its held-out states")
    ap.add_argument("--json", default=None)
    ap.add_argument("--even", type=int, default=None, help="N evenly spaced directions instead")
    args = ap.parse_args()
    if args.even:
        a = 2 * np.pi * np.arange(args.even) / args.even
        displace.RINGS = (tuple(np.stack([np.cos(a), np.sin(a)], axis=1)),)
    manifest = json.load(open(args.manifest)) if args.manifest else None
    n_dirs = len(directions(0))
    rows, per_state = [], []
    for task in args.tasks:
        t0 = time.time()
        env = LiberoTaskEnv(task, SimConfig(cameras=()))
        try:
            if manifest is not None:
                states = list(manifest["tasks"][str(task)]["heldout_init_states"])
            else:
                states = args.states if args.states else list(range(env.n_init_states))
            for d_cm in args.shifts:
                diag = every = 0
                for s in states:
                    env.reset(s, seed=0)
                    disp = displace_object(env, d_cm, s)
                    diag += disp.valid and disp.attempts <= len(DIAGONALS)
                    every += disp.valid
                    per_state.append({"task": task, "init_state": s, "shift_cm": d_cm, "valid": disp.valid,
                                      "attempts": disp.attempts, "direction": list(disp.direction)})
                rows.append((task, d_cm, len(states), diag, every))
        finally:
            env.close()
        print(f"task {task}: {time.time() - t0:.0f} s", flush=True)
    first = "diagonals only" if not args.even else "first 4 tried"
    print(f"\ntask  shift  states  valid ({first})  valid ({n_dirs} directions)")
    for task, d_cm, n, diag, every in rows:
        print(f"{task:>4}  {d_cm:>4g} cm  {n:>6}  {diag:>{len(first) + 8}}  {every:>{len(str(n_dirs)) + 16}}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"rows": [dict(zip(("task", "shift_cm", "states", "valid_diagonals", "valid_all"), r))
                                for r in rows], "states": per_state}, fh, indent=1)


if __name__ == "__main__":
    main()
