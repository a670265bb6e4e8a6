"""Per-step cost of streaming (cached GDN state + KV cache) vs recomputing the whole history.

For each host (tiny; the real Qwen3.5-0.8B dimensions with random weights), thread count (1, 2)
and history length t (50, 100, 200 control steps after a 12-token instruction):

* stream:    mean wall time of one ``policy.step`` at step t (cache prefilled with t-1 steps);
* recompute: wall time of one full-sequence ``policy(...)`` over the t steps (what a cache-less
             evaluator pays per control step);
* ratio:     recompute / stream.

    python bench/bench_streaming.py            # full run (real dims need ~6 GB RAM; minutes)
    python bench/bench_streaming.py --quick    # tiny host, t = 5, 10, one thread: smoke test
    python bench/bench_streaming.py --json out.json

Run it on a quiet machine: other processes on the same cores distort both columns.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import torch

from geocond.contracts import PolicyInputs
from geocond.features import FEATURE_DIMS
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import build_policy


def make_inputs(policy, B, T, L, seed=0):
    cfg = policy.config
    g = torch.Generator().manual_seed(seed)
    return PolicyInputs(
        instruction_ids=torch.randint(3, 250, (B, L), generator=g),
        vision=torch.randn(B, T, cfg.num_cameras * cfg.vision_dim, generator=g),
        proprio=torch.randn(B, T, cfg.proprio_dim, generator=g),
        prev_action=torch.randn(B, T, cfg.prev_action_dim, generator=g),
        features={f: torch.randn(B, T, d, generator=g) for f, d in FEATURE_DIMS.items()},
    )


def window(inp, a, b):
    return PolicyInputs(None, inp.vision[:, a:b], inp.proprio[:, a:b], inp.prev_action[:, a:b],
                        {k: v[:, a:b] for k, v in inp.features.items()})


def prefix(inp, t):
    w = window(inp, 0, t)
    w.instruction_ids = inp.instruction_ids
    return w


def bench_one(policy, t, L, repeats, stream_steps):
    inp = make_inputs(policy, 1, t + stream_steps, L)
    # stream: prefill t-1 steps, then time single steps t .. t+stream_steps-1
    stream = []
    for _ in range(repeats):
        state = policy.start_episode(inp.instruction_ids)
        if t > 1:
            policy.step_batch(state, window(inp, 0, t - 1))
        for s in range(t - 1, t - 1 + stream_steps):
            t0 = time.perf_counter()
            policy.step(state, window(inp, s, s + 1))
            stream.append(time.perf_counter() - t0)
    recompute = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        policy(prefix(inp, t))
        recompute.append(time.perf_counter() - t0)
    s, r = statistics.median(stream), statistics.median(recompute)
    return {"stream_s": s, "recompute_s": r, "ratio": r / s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="tiny host, t = 5, 10, one thread, one repeat")
    ap.add_argument("--hosts", default="tiny,qwen3.5-0.8b")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--lengths", default="50,100,200")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stream-steps", type=int, default=5, help="timed streaming steps per repeat")
    ap.add_argument("--instruction-len", type=int, default=12)
    ap.add_argument("--condition", default="f0", help="gate conditions exercise the in_proj_a hooks")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)
    if args.quick:
        args.hosts, args.threads, args.lengths, args.repeats, args.stream_steps = "tiny", "1", "5,10", 1, 2
    hosts = [h for h in args.hosts.split(",") if h]
    threads = [int(x) for x in args.threads.split(",")]
    lengths = [int(x) for x in args.lengths.split(",")]

    results = []
    print(f"{'host':<14} {'threads':>7} {'t':>5} {'stream ms':>10} {'recompute ms':>13} {'ratio':>7}")
    for host in hosts:
        policy = build_policy(GeocondConfig(condition=args.condition), BackboneConfig(source=host))
        policy.eval()
        if policy.gate is not None:
            with torch.no_grad():
                policy.gate.scale.fill_(0.1)  # a live gate, as after training
        for n in threads:
            torch.set_num_threads(n)
            with torch.inference_mode():
                bench_one(policy, min(lengths), args.instruction_len, 1, 1)  # warm-up
                for t in lengths:
                    r = bench_one(policy, t, args.instruction_len, args.repeats, args.stream_steps)
                    r.update(host=host, threads=n, t=t)
                    results.append(r)
                    print(f"{host:<14} {n:>7} {t:>5} {1e3 * r['stream_s']:>10.2f} {1e3 * r['recompute_s']:>13.2f} "
                          f"{r['ratio']:>7.1f}", flush=True)
        del policy
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
