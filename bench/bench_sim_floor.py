"""The simulator against its floor: the project's control step, robosuite's, and bare ``mj_step``
over the same substeps from the same state, all in one run:

    python bench/bench_sim_floor.py --task 0 --rounds 5 --block 10

Six variants, each in its own LIBERO environment (``bench/bench_env.py``'s set-up: built up front,
reset alike, the same pseudo-random actions), timed *interleaved*: every round runs ``--block``
control steps of each variant in turn (the order rotating by round), ``--rounds`` times, so a load
change hits them alike:

* ``stock``: ``LiberoTaskEnv.step(action, render=False)`` with ``control_step="robosuite"`` and
  robosuite's own contact test in LIBERO's success check (robosuite's ``env.step`` and
  ``check_contact``, as the project stepped before :mod:`geocond.sim.control_step` and
  :mod:`geocond.sim.contacts`);
* ``new``: the same with the default split step and contact test (physics only);
* ``new, stock contacts``: the split step with robosuite's contact test (what the contact test on
  geom ids saves);
* ``floor``: bare ``mujoco.mj_step`` for the same substeps, from a copy of ``new``'s state taken
  before its block, each substep's ``ctrl`` set to what ``new`` applied there (recorded in the
  timed pass: a copy of ``ctrl`` per substep, which counts against ``new``; the floor's ``ctrl``
  assignment counts against the floor). It visits the same states: the bench checks that the
  floor's final state is ``new``'s, bit for bit;
* ``stock rendered`` and ``new rendered``: ``step(action)`` with both cameras at ``--size``.

Every variant steps from the same states (rendering does not touch the physics, and the split step
is bit-identical to robosuite's: checked here after every round, on the full MuJoCo state). Times
per control step are medians, as thread CPU time (what the step costs, unaffected by the
scheduler handing the core to another process) and as wall time. Ratios: new / floor, stock /
floor, stock / new, new with stock contacts / new, and rendered / physics for each step. Threads
are pinned to one.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

PHYSICS = ("stock", "new", "new, stock contacts", "floor")
ROBOSUITES_CONTACT_TEST = ("stock", "new, stock contacts", "stock rendered")
RENDERED = ("stock rendered", "new rendered")
CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}


def _full_state(model, data) -> np.ndarray:
    """Everything MuJoCo's step starts from (time, qpos, qvel, act, the warm start, ctrl, ...)."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    out = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, out, spec)
    return out


def time_variants(task: int, size: int, rounds: int, block: int, warmup: int) -> tuple[dict, bool]:
    """{variant: {clock: [seconds per control step]}}, and whether every variant's state stayed
    bit-identical to the new step's (and the floor's replay ended in it) after every round."""
    from geocond.sim.configuration import SimConfig
    from geocond.sim.env import LiberoTaskEnv
    from geocond.sim.libero_setup import ensure_libero

    ensure_libero()  # sets MuJoCo's GL backend, which importing mujoco reads
    import mujoco

    actions = np.random.default_rng(0).uniform(-1, 1, (warmup + rounds * block, 7))
    actions[:, 6] = np.where(np.arange(len(actions)) % 16 < 8, -1.0, 1.0)  # the gripper opens and closes
    physics_only = SimConfig(cameras=())
    rendered = SimConfig(camera_size=size)
    envs = {}
    try:
        envs["stock"] = LiberoTaskEnv(task, physics_only, control_step="robosuite")
        envs["new"] = LiberoTaskEnv(task, physics_only)
        envs["new, stock contacts"] = LiberoTaskEnv(task, physics_only)
        envs["stock rendered"] = LiberoTaskEnv(task, rendered, control_step="robosuite")
        envs["new rendered"] = LiberoTaskEnv(task, rendered)
        for name, env in envs.items():
            if name in ROBOSUITES_CONTACT_TEST:
                del env.raw.check_contact  # geocond.sim.contacts' instance attribute: robosuite's method again
            env.reset(0, 0)
            for a in actions[:warmup]:  # a rendered variant builds its renderer here
                env.step(a, render=name in RENDERED)
        new = envs["new"]
        model = new.sim.model._model
        floor_data = mujoco.MjData(model)
        split_step = new._control_step
        applied: list[np.ndarray] = []
        new._control_step = lambda a: split_step(a, applied_controls=applied)
        times = {v: {c: [] for c in CLOCKS} for v in PHYSICS + RENDERED}
        identical = True

        def run(variant: str, chunk: np.ndarray) -> None:
            if variant == "floor":
                n = len(applied) // len(chunk)  # substeps per control step
                for controls in (applied[i * n:(i + 1) * n] for i in range(len(chunk))):
                    t = {c: clock() for c, clock in CLOCKS.items()}
                    for ctrl in controls:
                        floor_data.ctrl[:] = ctrl
                        mujoco.mj_step(model, floor_data)
                    for c, clock in CLOCKS.items():
                        times[variant][c].append(clock() - t[c])
                return
            env, render = envs[variant], variant in RENDERED
            for a in chunk:
                t = {c: clock() for c, clock in CLOCKS.items()}
                env.step(a, render=render)
                for c, clock in CLOCKS.items():
                    times[variant][c].append(clock() - t[c])

        order = list(PHYSICS + RENDERED)
        for r in range(rounds):
            chunk = actions[warmup + r * block: warmup + (r + 1) * block]
            mujoco.mj_setState(model, floor_data, _full_state(model, new.sim.data._data),
                               mujoco.mjtState.mjSTATE_INTEGRATION)
            applied.clear()
            variants = order[r % len(order):] + order[:r % len(order)]
            if variants.index("floor") < variants.index("new"):  # the floor replays what new applied
                variants.remove("floor")
                variants.insert(variants.index("new") + 1, "floor")
            for variant in variants:
                run(variant, chunk)
            reference = _full_state(model, new.sim.data._data)
            states = [_full_state(model, floor_data)] + [
                _full_state(env.sim.model._model, env.sim.data._data) for name, env in envs.items() if name != "new"]
            identical &= all(np.array_equal(reference, s) for s in states)
        return times, identical
    finally:
        for env in envs.values():
            env.close()


def summarize(times: dict) -> dict:
    median = {c: {v: statistics.median(times[v][c]) for v in times} for c in CLOCKS}
    ratios = {}
    for c, m in median.items():
        ratios[c] = {
            "new / floor": m["new"] / m["floor"],
            "stock / floor": m["stock"] / m["floor"],
            "stock / new": m["stock"] / m["new"],
            "new, stock contacts / new": m["new, stock contacts"] / m["new"],
            "stock rendered / stock": m["stock rendered"] / m["stock"],
            "new rendered / new": m["new rendered"] / m["new"],
            "render part, new / stock": (m["new rendered"] - m["new"]) / (m["stock rendered"] - m["stock"]),
        }
    return {"median_ms": {c: {v: 1e3 * t for v, t in m.items()} for c, m in median.items()}, "ratios": ratios}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--size", type=int, default=128, help="camera size of the rendered variants (SimConfig's default)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--block", type=int, default=10, help="control steps of one variant per round")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)

    import torch  # LIBERO imports it; one thread so that timings are comparable

    torch.set_num_threads(1)
    load = os.getloadavg()
    times, identical = time_variants(args.task, args.size, args.rounds, args.block, args.warmup)
    out = summarize(times)
    print(f"task {args.task}, {args.rounds} rounds x {args.block} control steps per variant, interleaved; "
          f"load average {load[0]:.2f} at the start, {os.getloadavg()[0]:.2f} at the end")
    print(f"{'variant':20s} {'cpu ms':>8s} {'wall ms':>8s}   (median per control step)")
    for v in PHYSICS + RENDERED:
        print(f"{v:20s} {out['median_ms']['cpu'][v]:8.2f} {out['median_ms']['wall'][v]:8.2f}")
    print(f"{'ratio':28s} {'cpu':>6s} {'wall':>6s}")
    for name in out["ratios"]["cpu"]:
        print(f"{name:28s} {out['ratios']['cpu'][name]:6.2f} {out['ratios']['wall'][name]:6.2f}")
    print(f"states bit-identical across variants and the floor's replay, every round: {'yes' if identical else 'NO'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"task": args.task, "size": args.size, "rounds": args.rounds, "block": args.block,
                       "load_average": load, "identical": identical, **out}, f, indent=2)
    return 0 if identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
