"""Closed-loop rollout cost per control step: a policy queried every step (``open_loop_steps: 1``,
every frame rendered) against one that executes its whole chunk (``open_loop_steps: 8``, only
the query frames rendered), and a physics-only step, all in one run:

    python bench/bench_rollout.py --task 0 --rounds 4 --steps 80

Each setting is a real policy of the tiny host (c0: both cameras through the vision tower,
random weights) rolled out by :func:`geocond.evaluate.rollout.run_episode` in its own LIBERO
environment, from the same initial state; the settings are timed interleaved, ``--rounds`` times,
so a load change hits them alike, and the ratios come from the same rounds. The policies are
untrained, so every episode runs the whole ``--steps`` horizon. One torch thread. Run it on a
quiet machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np


class ResetTimer:
    """Times ``geocond.evaluate.episode.start_scene`` (the reset and settling, which run_episode's
    ``wall_s`` includes) so that only the control steps are compared."""

    def __enter__(self):
        from geocond.evaluate import episode

        self.module, self.original, self.seconds = episode, episode.start_scene, 0.0

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return self.original(*a, **k)
            finally:
                self.seconds += time.perf_counter() - t0

        episode.start_scene = timed
        return self

    def __exit__(self, *exc):
        self.module.start_scene = self.original


def build_runner(open_loop_steps: int):
    from geocond.evaluate.rollout import PolicyRunner
    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.factory import create_policy
    from geocond.model.vision import VisionEncoder
    from geocond.policies import get_policy

    loaded = create_policy(get_policy("c0"), BackboneConfig("tiny"), 0, {"open_loop_steps": open_loop_steps},
                           {"proprio_dim": 8})
    return PolicyRunner(loaded, VisionEncoder(loaded.backbone))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--init-state", type=int, default=0)
    ap.add_argument("--steps", type=int, default=80, help="control steps per episode (the horizon)")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--camera-size", type=int, default=32)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import torch

    from geocond.evaluate.rollout import EpisodeSpec, run_episode
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv

    torch.set_num_threads(1)
    sim = SimConfig(camera_size=args.camera_size, max_steps=args.steps)
    runners = {f"open_loop_steps {n}": build_runner(n) for n in (1, 8)}
    envs = {name: LiberoTaskEnv(args.task, sim) for name in [*runners, "physics only"]}
    spec = EpisodeSpec("main", episode=args.init_state, seed=0)
    reset = ResetTimer()
    queries = {name: 0 for name in runners}
    for name, runner in runners.items():  # count the policy's queries (one token each)
        step = runner.policy.step
        runner.policy.step = lambda state, inputs, step=step, name=name: queries.__setitem__(name, queries[name] + 1) \
            or step(state, inputs)
    times: dict[str, list[float]] = {name: [] for name in envs}
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (args.steps, 7))
    try:
        for _ in range(args.rounds):
            for name, env in envs.items():
                if name in runners:
                    with reset:
                        out = run_episode(env, runners[name], spec)
                    if out["error"]:
                        raise SystemExit(f"{name}: {out['error']}")
                    times[name].append((out["wall_s"] - reset.seconds) / out["steps"])
                else:  # the same env's steps without a policy or cameras
                    env.reset(args.init_state, 0)
                    t0 = time.perf_counter()
                    for a in actions:
                        env.step(a, render=False)
                    times[name].append((time.perf_counter() - t0) / len(actions))
    finally:
        for env in envs.values():
            env.close()
    queries = {name: n // args.rounds for name, n in queries.items()}
    med = {name: statistics.median(t) for name, t in times.items()}
    physics = med["physics only"]
    print(f"task {args.task}, {args.camera_size} px, {args.steps}-step episodes, median of {args.rounds} rounds")
    print(f"{'setting':20s} {'ms/step':>8s} {'/ physics':>10s} {'/ open_loop 1':>14s}")
    for name, m in med.items():
        print(f"{name:20s} {1e3 * m:8.1f} {m / physics:10.2f} {m / med['open_loop_steps 1']:14.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "median_s_per_step": med, "rounds": times,
                       "policy_queries_per_episode": queries}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
