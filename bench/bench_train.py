"""Training cost per step of the tiny host on CPU, and where it goes.

For each batch size it times the trainer's own step (:func:`geocond.train.loop.optimization_step`
on batches from its ``EpisodeBatcher``) in three parts: forward (with the event-weighted L1),
backward, and clipping + AdamW; and, inside the forward, the share of transformers' chunked gated
delta rule (the GDN layers' core). Each is measured twice in the same process, alternating, with
the delta rule in 64-token chunks (transformers' default) and in the
:data:`geocond.model.backbone.CPU_DELTA_RULE_CHUNK`-token chunks geocond uses on CPU; the last
column is the ratio. Episodes are random, of LIBERO-Spatial lengths (``--min-len``..``--max-len``
control steps), on the tiny host's real classes.

    python bench/bench_train.py                      # c0 and c2, batches 1 4 8; token layouts at batch 16
    python bench/bench_train.py --batches 4 --steps 20 --json train.json
    python bench/bench_train.py --conditions c2 --batches 16 32 --open-loop-steps 8 --compile   # batch scaling; torch.compile

Run it on a quiet machine (one torch thread; another process on the same cores distorts it).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

DEFAULT_CHUNK = 64  # transformers' torch_chunk_gated_delta_rule default


class DeltaRuleTimer:
    """Sets the delta rule's chunk size and sums the time spent in it (forward only)."""

    def __init__(self):
        from transformers.models.qwen3_5 import modeling_qwen3_5

        self.module = modeling_qwen3_5
        self.wrapped = modeling_qwen3_5.torch_chunk_gated_delta_rule  # geocond's CPU wrapper
        self.chunk, self.seconds = DEFAULT_CHUNK, 0.0

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.wrapped.__wrapped__(*args, **{**kwargs, "chunk_size": self.chunk})
        finally:
            self.seconds += time.perf_counter() - t0

    def __enter__(self):
        self.module.torch_chunk_gated_delta_rule = self
        return self

    def __exit__(self, *exc):
        self.module.torch_chunk_gated_delta_rule = self.wrapped


def timed_step(policy, batch, params, optimizer, scheduler, cfg, timer) -> dict:
    """The parts of optimization_step, timed one by one (same operations, same order)."""
    import torch

    from geocond.train.loop import l1_losses

    timer.seconds = 0.0
    t0 = time.perf_counter()
    objective, _plain = l1_losses(policy(batch.inputs), batch)
    t1 = time.perf_counter()
    optimizer.zero_grad(set_to_none=True)
    objective.backward()
    t2 = time.perf_counter()
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
    optimizer.step()
    scheduler.step()
    t3 = time.perf_counter()
    return {"forward": t1 - t0, "backward": t2 - t1, "optimizer": t3 - t2, "step": t3 - t0,
            "delta_rule_forward": timer.seconds}


class TrainingSetup:
    """The tiny host's policy of ``condition`` in training mode (its real classes), random episodes
    of LIBERO lengths, and the trainer's optimizer: what each measurement below steps."""

    def __init__(self, condition: str, batch_size: int, n_episodes: int, args):
        from bench_gpu_paper import random_episodes
        from geocond.model.backbone import load_backbone
        from geocond.model.configuration import BackboneConfig
        from geocond.model.configuration_geocond import GeocondConfig
        from geocond.model.modeling_geocond import GeocondPolicy
        from geocond.train.configuration import TrainConfig
        from geocond.train.loop import make_optimizer

        self.condition = condition
        self.backbone = load_backbone(BackboneConfig(source="tiny", seed=0))
        self.policy = GeocondPolicy(GeocondConfig(condition=condition), self.backbone).train()
        pc = self.policy.config
        self.cfg = TrainConfig(batch_size=batch_size, steps=10_000, warmup_steps=1)
        self.episodes = random_episodes(n_episodes, args.min_len, args.max_len, pc.num_cameras * pc.vision_dim,
                                        pc.proprio_dim)
        self.params, self.optimizer, self.scheduler = make_optimizer(self.policy, self.cfg)

    def batcher(self, instruction_tokens: int, open_loop_steps: int):
        """Batches as the trainer draws them, with the instruction as ``instruction_tokens`` tokens."""
        import torch

        from bench_gpu_paper import FixedLengthInstructions
        from geocond.model.tokenizer import InstructionTokenizer
        from geocond.train.batching import EpisodeBatcher

        pc = self.policy.config
        tokenizer = InstructionTokenizer(FixedLengthInstructions(self.backbone.text_config.vocab_size,
                                                                 instruction_tokens))
        return EpisodeBatcher(self.episodes, self.condition, pc.chunk, tokenizer, self.cfg,
                              torch.Generator().manual_seed(0), prev_action_steps=pc.prev_action_steps,
                              open_loop_steps=open_loop_steps)

    def step(self, batch) -> None:
        from geocond.train.loop import optimization_step

        optimization_step(self.policy, batch, self.params, self.optimizer, self.scheduler, self.cfg)


def bench(condition: str, batch_size: int, args) -> dict:
    setup = TrainingSetup(condition, batch_size, max(batch_size, 8), args)
    batcher = setup.batcher(18, args.open_loop_steps)
    parts: dict[int, list[dict]] = {DEFAULT_CHUNK: [], args.chunk: []}
    with DeltaRuleTimer() as timer:
        for i in range(args.warmup + args.steps):
            batch = batcher.sample()
            for chunk in parts:  # the same batch under both chunk sizes, alternating
                timer.chunk = chunk
                row = timed_step(setup.policy, batch, setup.params, setup.optimizer, setup.scheduler, setup.cfg,
                                 timer)
                if i >= args.warmup:
                    parts[chunk].append(row)
    med = {chunk: {k: statistics.median(r[k] for r in rows) for k in rows[0]} for chunk, rows in parts.items()}
    return {"condition": condition, "batch": batch_size, "chunks": {str(c): m for c, m in med.items()},
            "speedup": med[DEFAULT_CHUNK]["step"] / med[args.chunk]["step"]}


def token_layouts(args) -> list[dict]:
    """A training step (c0, batch ``--layout-batch``) for each token layout of an episode: the
    instruction as 90 bytes (the tiny host's byte tokenizer before) or as 18 BPE tokens, and a
    token per control step (``open_loop_steps`` 1) or per query of an 8-step open-loop chunk.
    The four are timed alternating on the same policy, so their ratios come from the same rounds."""
    setup = TrainingSetup("c0", args.layout_batch, 16, args)
    layouts = {(tokens, n): setup.batcher(tokens, n) for tokens in (90, 18) for n in (1, 8)}
    times: dict[tuple, list[float]] = {k: [] for k in layouts}
    for i in range(args.warmup + args.steps):
        for key, batcher in layouts.items():
            batch = batcher.sample()
            t0 = time.perf_counter()
            setup.step(batch)
            if i >= args.warmup:
                times[key].append(time.perf_counter() - t0)
    base = statistics.median(times[(90, 1)])
    return [{"instruction_tokens": tokens, "open_loop_steps": n, "step_s": statistics.median(t),
             "ratio_to_bytes_every_step": base / statistics.median(t)} for (tokens, n), t in times.items()]


def compiled_step(args) -> dict:
    """Eager vs ``torch.compile`` (inductor, static shapes) on one fixed batch of the default run's
    layout (c2, batch ``--layout-batch``, 18 instruction tokens, a token per 8-step query): the
    one-off compile time, both steady-state step times, and the steps a run needs to earn the
    compile back. Dynamic shapes do not compile on this torch (an inductor stride-order error), and a
    run's batches vary in length, so a real run would compile per batch shape."""
    import torch

    setup = TrainingSetup("c2", args.layout_batch, args.layout_batch, args)
    batch = setup.batcher(18, 8).sample()

    def median_step() -> float:
        for _ in range(args.warmup):
            setup.step(batch)
        times = []
        for _ in range(args.steps):
            t0 = time.perf_counter()
            setup.step(batch)
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    eager = median_step()
    setup.policy.forward = torch.compile(setup.policy.forward, dynamic=False)
    t0 = time.perf_counter()
    setup.step(batch)  # compiles forward and backward
    compile_s = time.perf_counter() - t0
    compiled = median_step()
    return {"batch": args.layout_batch, "eager_step_s": eager, "compiled_step_s": compiled,
            "speedup": eager / compiled, "compile_s": compile_s,
            "break_even_steps": compile_s / max(eager - compiled, 1e-9)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--conditions", nargs="+", default=["c0", "c2"])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 8])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--min-len", type=int, default=110)
    ap.add_argument("--max-len", type=int, default=180)
    ap.add_argument("--layout-batch", type=int, default=16, help="batch of the token-layout comparison (0: skip it)")
    ap.add_argument("--open-loop-steps", type=int, default=1,
                    help="control steps per token in the batch-size rows (1: a token per step; the runs use 8)")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile against eager (c2, --layout-batch)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import torch

    from geocond.model.backbone import CPU_DELTA_RULE_CHUNK

    torch.set_num_threads(1)
    args.chunk = CPU_DELTA_RULE_CHUNK
    rows = [bench(c, b, args) for c in args.conditions for b in args.batches]
    print(f"tiny host, CPU, 1 thread, episodes of {args.min_len}-{args.max_len} steps, a token per "
          f"{args.open_loop_steps} control step(s), median of {args.steps} steps; "
          f"ms per step (forward / backward / optimizer; delta rule = its share of the forward)")
    print(f"{'cond':5s} {'B':>3s} {'chunk':>5s} {'step':>7s} {'fwd':>7s} {'bwd':>7s} {'opt':>6s} {'delta rule':>10s} "
          f"{'per episode':>11s} {'64/' + str(args.chunk):>6s}")
    for r in rows:
        for chunk, m in r["chunks"].items():
            speed = f"{r['speedup']:6.2f}" if chunk == str(args.chunk) else ""
            print(f"{r['condition']:5s} {r['batch']:3d} {chunk:>5s} {1e3 * m['step']:7.1f} {1e3 * m['forward']:7.1f} "
                  f"{1e3 * m['backward']:7.1f} {1e3 * m['optimizer']:6.1f} "
                  f"{100 * m['delta_rule_forward'] / m['forward']:9.0f}% {1e3 * m['step'] / r['batch']:11.1f} {speed}")
    layouts = token_layouts(args) if args.layout_batch else []
    if layouts:
        print(f"\ntoken layouts, c0, batch {args.layout_batch}: ms per step and speed-up over 90 instruction bytes "
              f"+ a token per control step")
        for r in layouts:
            print(f"instruction {r['instruction_tokens']:2d} tokens, open_loop_steps {r['open_loop_steps']}: "
                  f"{1e3 * r['step_s']:7.1f} ms  {r['ratio_to_bytes_every_step']:5.2f}x")
    compiled = compiled_step(args) if args.compile else None
    if compiled:
        print(f"\ntorch.compile, c2, batch {compiled['batch']}, an 8-step query per token: eager "
              f"{1e3 * compiled['eager_step_s']:.1f} ms, compiled {1e3 * compiled['compiled_step_s']:.1f} ms "
              f"({compiled['speedup']:.2f}x) after {compiled['compile_s']:.0f} s of compiling: "
              f"{compiled['break_even_steps']:.0f} steps to break even")
    if args.json:
        Path(args.json).write_text(json.dumps({"chunks": rows, "token_layouts": layouts, "compile": compiled},
                                              indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
