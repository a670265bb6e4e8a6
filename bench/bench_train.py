"""Training cost per step of the tiny host on CPU: the trainer's code path against transformers'
reference kernels, and where the time goes.

For each condition and batch size it times a training step (the operations of
:func:`geocond.train.loop.optimization_step`, on batches from the trainer's ``EpisodeBatcher``) in
three parts: forward (with the event-weighted L1), backward, and clipping + AdamW; and, inside the
forward, the share of the gated delta rule (the GDN layers' core). Two code paths run alternately
on the same batches, in the same process, on the same policy:

* ``reference``: transformers' torch kernels (the chunked gated delta rule in
  :data:`geocond.model.delta_rule.CPU_DELTA_RULE_CHUNK`-token chunks, the oneDNN causal
  convolution) and AdamW and gradient clipping as torch's per-parameter loops (its CPU default):
  the trainer's step before :mod:`geocond.model.delta_rule`;
* ``geocond``: the trainer's own step: :func:`geocond.model.delta_rule.install_cpu_kernels`'
  kernels and multi-tensor AdamW and clipping (:func:`geocond.train.loop.make_optimizer`).

The last column is the ratio reference / geocond of the median steps. Episodes are random, of
LIBERO-Spatial lengths (``--min-len``..``--max-len`` control steps), on the tiny host's real classes.

    python bench/bench_train.py --conditions c0 --batches 16 --open-loop-steps 8 --layout-batch 0 --steps 8 --warmup 2
    python bench/bench_train.py                      # c0 and c2, batches 1 4 8; token layouts at batch 16
    python bench/bench_train.py --batches 4 --steps 20 --json train.json
    python bench/bench_train.py --conditions c2 --batches 16 --open-loop-steps 8 --compile   # and train.compile
    python bench/bench_train.py --batches 16 --open-loop-steps 8 --layout-batch 0 --diverge 300  # do trained policies change?
    python bench/bench_train.py --conditions c2 --batches 16 --open-loop-steps 8 --layout-batch 0 --steps 4 --floor  # what bounds the compiled step

One torch thread, as the workflow's training jobs (``train.threads``). Run it on a quiet machine:
another process on the same cores slows both paths, so only the ratio of one run means anything
on a busy one.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

sys.path.insert(0, str(Path(__file__).resolve().parent))

PATHS = ("reference", "geocond")


@dataclass
class CodePath:
    """The kernels the GDN layers call (module globals of transformers' Qwen3.5 model) and
    whether clipping and AdamW run as multi-tensor kernels."""

    name: str
    delta_rule: Callable
    conv: Callable
    foreach: bool


def code_paths() -> dict[str, CodePath]:
    from transformers.models.qwen3_5 import modeling_qwen3_5

    from geocond.model.delta_rule import CPU_DELTA_RULE_CHUNK, install_cpu_kernels

    install_cpu_kernels()
    ours, our_conv = modeling_qwen3_5.torch_chunk_gated_delta_rule, modeling_qwen3_5.causal_conv1d_fn
    theirs = functools.partial(ours.__wrapped__, chunk_size=CPU_DELTA_RULE_CHUNK)
    return {"reference": CodePath("reference", theirs, our_conv.__wrapped__, foreach=False),
            "geocond": CodePath("geocond", ours, our_conv, foreach=True)}


class KernelSwitch:
    """Puts a code path's kernels in place (the delta rule wrapped in a timer that sums the
    seconds spent in it) and puts geocond's back on exit."""

    def __init__(self, paths: dict[str, CodePath]):
        from transformers.models.qwen3_5 import modeling_qwen3_5

        self.module, self.paths, self.seconds = modeling_qwen3_5, paths, 0.0
        self.installed = (modeling_qwen3_5.torch_chunk_gated_delta_rule, modeling_qwen3_5.causal_conv1d_fn)
        self.active = paths["geocond"]

    def use(self, name: str, timed: bool = True) -> CodePath:
        """``timed`` False: the path's own functions, as a compiled graph was traced with them."""
        self.active = self.paths[name]
        self.module.torch_chunk_gated_delta_rule = self.timed if timed else self.active.delta_rule
        self.module.causal_conv1d_fn = self.active.conv
        return self.active

    def timed(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.active.delta_rule(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.module.torch_chunk_gated_delta_rule, self.module.causal_conv1d_fn = self.installed


def timed_step(policy, batch, params, optimizer, scheduler, cfg, switch: KernelSwitch, foreach: bool) -> dict:
    """The operations of optimization_step in its order, timed one by one; ``foreach`` False runs
    clipping as torch's per-parameter loop (the optimizer brings its own setting)."""
    import torch

    from geocond.train.loop import l1_losses

    switch.seconds = 0.0
    t0 = time.perf_counter()
    objective, _plain = l1_losses(policy(batch.inputs), batch)
    t1 = time.perf_counter()
    optimizer.zero_grad(set_to_none=True)
    objective.backward()
    t2 = time.perf_counter()
    if cfg.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip, foreach=foreach)
    optimizer.step()
    scheduler.step()
    t3 = time.perf_counter()
    return {"forward": t1 - t0, "backward": t2 - t1, "optimizer": t3 - t2, "step": t3 - t0,
            "delta_rule_forward": switch.seconds}


class TrainingSetup:
    """The tiny host's policy of ``condition`` in training mode (its real classes), random episodes
    of LIBERO lengths, and an optimizer and schedule per code path over the same parameters:
    the trainer's (``make_optimizer``) for geocond, torch's per-parameter AdamW for reference."""

    def __init__(self, condition: str, batch_size: int, n_episodes: int, args):
        import torch
        from bench_gpu_paper import random_episodes

        from geocond.model.backbone import load_backbone
        from geocond.model.configuration_backbone import BackboneConfig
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
        reference = torch.optim.AdamW(self.params, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay, foreach=False)
        self.optimizers = {"geocond": (self.optimizer, self.scheduler),
                           "reference": (reference, torch.optim.lr_scheduler.LambdaLR(reference, lambda s: 1.0))}

    def batcher(self, instruction_tokens: int, open_loop_steps: int, pad_to_longest: bool = False):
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
                              open_loop_steps=open_loop_steps, pad_to_longest=pad_to_longest)

    def timed_step(self, batch, switch: KernelSwitch, name: str, timed: bool = True, model=None) -> dict:
        """``model``: what the forward calls (the policy itself, or the policy compiled)."""
        path = switch.use(name, timed)
        optimizer, scheduler = self.optimizers[name]
        return timed_step(self.policy if model is None else model, batch, self.params, optimizer, scheduler, self.cfg, switch,
                          path.foreach)

    def step(self, batch) -> None:
        from geocond.train.loop import optimization_step

        optimization_step(self.policy, batch, self.params, self.optimizer, self.scheduler, self.cfg)


def interleaved(run: Callable[..., dict], names, rounds: int, warmup: int, draw: Callable = lambda: None
                ) -> dict[str, list[dict]]:
    """``run(name, drawn)`` for every name in each round, on what ``draw()`` returned at the round's
    start, the order reversed every other round; the rows after ``warmup`` rounds."""
    rows: dict[str, list[dict]] = {name: [] for name in names}
    for i in range(warmup + rounds):
        drawn = draw()
        for name in (names if i % 2 == 0 else names[::-1]):
            row = run(name, drawn)
            if i >= warmup:
                rows[name].append(row)
    return rows


def bench(condition: str, batch_size: int, args, paths) -> dict:
    setup = TrainingSetup(condition, batch_size, max(batch_size, 8), args)
    batcher = setup.batcher(18, args.open_loop_steps)
    with KernelSwitch(paths) as switch:
        rows = interleaved(lambda name, batch: setup.timed_step(batch, switch, name), PATHS, args.steps, args.warmup,
                           draw=batcher.sample)
    med = {name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in rows.items()}
    return {"condition": condition, "batch": batch_size, "paths": med,
            "speedup": med["reference"]["step"] / med["geocond"]["step"]}


def token_layouts(args) -> list[dict]:
    """A training step (c0, batch ``--layout-batch``, the trainer's step) for each token layout of an
    episode: the instruction as 90 bytes (the tiny host's byte tokenizer before) or as 18 BPE
    tokens, and a token per control step (``open_loop_steps`` 1) or per query of an 8-step open-loop
    chunk. The four are timed alternating on the same policy, so their ratios come from the same rounds."""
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


def compiled_step(args, paths) -> dict:
    """Both code paths eager and the trainer's compiled step (``train.compile``:
    :func:`geocond.train.loop.compiled`, inductor, static shapes), interleaved on the same drawn
    sequences (c2, batch ``--compile-batch``, 18 instruction tokens, a token per 8-step query): the
    eager paths on the trainer's batches, padded to the batch's longest sequence, the compiled one
    on the same batches padded to the longest of all (``pad_to_longest``, one shape for the run).
    Reports the first compiled step's seconds (a cold or warm compile cache, as the counters say:
    inductor's cache is ``TORCHINDUCTOR_CACHE_DIR``), the steady steps, and the ratios to reference."""
    from torch._dynamo.utils import counters

    from geocond.train.loop import compiled

    setup = TrainingSetup("c2", args.compile_batch, max(args.compile_batch, 8), args)
    eager_batches, padded_batches = setup.batcher(18, 8), setup.batcher(18, 8, pad_to_longest=True)
    model = compiled(setup.policy)
    variants = {"reference": ("reference", None), "geocond": ("geocond", None), "geocond compiled": ("geocond", model)}
    with KernelSwitch(paths) as switch:
        def run(variant, drawn):
            name, forward = variants[variant]
            batch = drawn[1] if forward is not None else drawn[0]
            # compiled: geocond's kernels untimed, as traced (a timer would split the graph)
            return setup.timed_step(batch, switch, name, timed=forward is None, model=forward)

        def draw():  # the same sequences and noise from both batchers (their generators step together)
            return eager_batches.sample(), padded_batches.sample()

        t0 = time.perf_counter()
        run("geocond compiled", draw())  # compiles forward and backward
        compile_s = time.perf_counter() - t0
        cache = {k: dict(counters[k]) for k in ("inductor", "aot_autograd")}
        rows = interleaved(run, list(variants), args.steps, args.warmup, draw=draw)
    med = {v: statistics.median(r["step"] for r in rs) for v, rs in rows.items()}
    return {"batch": args.compile_batch, "step_s": med, "ratio_to_reference": {v: med["reference"] / s for v, s in med.items()},
            "compiled_to_eager": med["geocond"] / med["geocond compiled"],
            "first_compiled_step_s": compile_s, "graph_breaks": sum(counters["graph_break"].values()),
            "cache": {"fx_graph_hits": cache["inductor"].get("fxgraph_cache_hit", 0),
                      "fx_graph_misses": cache["inductor"].get("fxgraph_cache_miss", 0),
                      "autograd_hits": cache["aot_autograd"].get("autograd_cache_hit", 0),
                      "autograd_misses": cache["aot_autograd"].get("autograd_cache_miss", 0)}}


def divergence(args, paths) -> dict:
    """The same policy trained ``--diverge`` steps from the same initial weights on the same batches
    (c2, batch 16, the trainer's schedule at lr 3e-3), once under each code path: the plain L1 of
    every step and the largest weight difference at the end. The paths round differently; how far
    training carries that is what decides whether trained policies, and their records, change."""
    import copy

    from geocond.train.loop import make_optimizer, optimization_step

    setup = TrainingSetup("c2", 16, 24, args)
    setup.cfg.steps, setup.cfg.lr = args.diverge, 3e-3
    batcher = setup.batcher(18, 8)
    batches = [batcher.sample() for _ in range(args.diverge)]
    initial = copy.deepcopy(setup.policy.state_dict())
    curves, weights = {}, {}
    with KernelSwitch(paths) as switch:
        for name in PATHS:
            setup.policy.load_state_dict(initial)
            params, optimizer, scheduler = make_optimizer(setup.policy, setup.cfg)  # bit-identical to the loops
            switch.use(name, timed=False)
            curves[name] = [float(optimization_step(setup.policy, b, params, optimizer, scheduler, setup.cfg))
                            for b in batches]
            weights[name] = [p.detach().clone() for p in params]
    return {"steps": args.diverge, "l1": curves,
            "max_weight_difference": max(float((p - q).abs().max()) for p, q in zip(*weights.values())),
            "max_weight": max(float(p.abs().max()) for p in weights["reference"])}


def compute_floor(args, paths) -> dict:
    """What bounds the compiled step (c2, batch ``--compile-batch``, padded as ``train.compile``
    pads): the floating-point operations of one forward + backward by operator
    (``torch.utils.flop_counter``: matrix products only), and, over 5 compiled steps under
    ``torch.profiler``, each heavy operator's self time per step and the rate it ran at."""
    from torch.profiler import ProfilerActivity, profile
    from torch.utils.flop_counter import FlopCounterMode

    from geocond.train.loop import compiled, l1_losses

    setup = TrainingSetup("c2", args.compile_batch, max(args.compile_batch, 8), args)
    batches = setup.batcher(18, 8, pad_to_longest=True)
    batch = batches.sample()
    with FlopCounterMode(display=False) as counter:
        objective, _plain = l1_losses(setup.policy(batch.inputs), batch)
        objective.backward()
    flops = {str(op).split(".")[-1]: n for op, n in counter.get_flop_counts()["Global"].items()}
    model = compiled(setup.policy)
    steps = 5
    with KernelSwitch(paths) as switch:
        for _ in range(3):  # compiles, then warms up
            setup.timed_step(batches.sample(), switch, "geocond", timed=False, model=model)
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            t0 = time.perf_counter()
            for _ in range(steps):
                setup.timed_step(batches.sample(), switch, "geocond", timed=False, model=model)
            step_s = (time.perf_counter() - t0) / steps
    self_s = {e.key: e.self_cpu_time_total / 1e6 / steps for e in prof.key_averages()}
    ops = {name: self_s.get(f"aten::{name}", 0.0) for name in ("mm", "bmm", "addmm", "linalg_solve_triangular")}
    return {"batch": args.compile_batch, "step_s": step_s, "gflop": {k: v / 1e9 for k, v in flops.items()},
            "op_s": ops, "compiled_kernels_s": sum(t for k, t in self_s.items() if "CompiledFxGraph" in k)}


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
    ap.add_argument("--compile", action="store_true",
                    help="also time torch.compile of geocond's path against both eager paths (c2, --compile-batch)")
    ap.add_argument("--compile-batch", type=int, default=16)
    ap.add_argument("--diverge", type=int, default=0, metavar="STEPS",
                    help="also train STEPS steps under each path from the same start (0: skip)")
    ap.add_argument("--floor", action="store_true",
                    help="also count the compiled step's FLOPs and time its heavy operators (c2, --compile-batch)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    paths = code_paths()
    rows = [bench(c, b, args, paths) for c in args.conditions for b in args.batches]
    print(f"tiny host, CPU, 1 thread, episodes of {args.min_len}-{args.max_len} steps, a token per "
          f"{args.open_loop_steps} control step(s), median of {args.steps} steps, the two paths alternating; "
          f"ms per step (forward / backward / optimizer; delta rule = its share of the forward)")
    print(f"{'cond':5s} {'B':>3s} {'path':>9s} {'step':>7s} {'fwd':>7s} {'bwd':>7s} {'opt':>6s} {'delta rule':>10s} "
          f"{'per episode':>11s} {'ref/geocond':>11s}")
    for r in rows:
        for name, m in r["paths"].items():
            speed = f"{r['speedup']:10.2f}x" if name == "geocond" else ""
            print(f"{r['condition']:5s} {r['batch']:3d} {name:>9s} {1e3 * m['step']:7.1f} {1e3 * m['forward']:7.1f} "
                  f"{1e3 * m['backward']:7.1f} {1e3 * m['optimizer']:6.1f} "
                  f"{100 * m['delta_rule_forward'] / m['forward']:9.0f}% {1e3 * m['step'] / r['batch']:11.1f} {speed}")
    layouts = token_layouts(args) if args.layout_batch else []
    if layouts:
        print(f"\ntoken layouts, c0, batch {args.layout_batch}: ms per step and speed-up over 90 instruction bytes "
              f"+ a token per control step")
        for r in layouts:
            print(f"instruction {r['instruction_tokens']:2d} tokens, open_loop_steps {r['open_loop_steps']}: "
                  f"{1e3 * r['step_s']:7.1f} ms  {r['ratio_to_bytes_every_step']:5.2f}x")
    compiled = compiled_step(args, paths) if args.compile else None
    if compiled:
        c = compiled["cache"]
        print(f"\ntorch.compile (train.compile), c2, batch {compiled['batch']}, an 8-step query per token: first "
              f"compiled step {compiled['first_compiled_step_s']:.1f} s (inductor cache: {c['fx_graph_hits']} hits, "
              f"{c['fx_graph_misses']} misses; autograd cache: {c['autograd_hits']} hits, {c['autograd_misses']} "
              f"misses; {compiled['graph_breaks']} graph breaks); ms per step and ratio to reference")
        for v, s in compiled["step_s"].items():
            print(f"{v:17s} {1e3 * s:7.1f} ms  {compiled['ratio_to_reference'][v]:5.2f}x")
        print(f"compiled / eager (the trainer's two settings): {compiled['compiled_to_eager']:.2f}x")
    floor = compute_floor(args, paths) if args.floor else None
    if floor:
        total = sum(floor["gflop"].values())
        print(f"\nthe compiled step's work, c2, batch {floor['batch']}: {total:.3f} GFLOP of matrix products per "
              f"step ({', '.join(f'{k} {v:.3f}' for k, v in floor['gflop'].items())}); "
              f"{1e3 * floor['step_s']:.1f} ms a step under the profiler, {total / floor['step_s']:.0f} GFLOP/s")
        for name, seconds in floor["op_s"].items():
            rate = f"{floor['gflop'][name] / seconds:6.0f} GFLOP/s" if name in floor["gflop"] and seconds else ""
            print(f"  aten::{name:24s} {1e3 * seconds:6.2f} ms a step  {rate}")
        print(f"  inductor's fused kernels        {1e3 * floor['compiled_kernels_s']:6.2f} ms a step")
    diverged = divergence(args, paths) if args.diverge else None
    if diverged:
        ref, ours = diverged["l1"]["reference"], diverged["l1"]["geocond"]
        print("\ntraining c2 from the same start on the same batches, plain L1 (reference / geocond):")
        for step in sorted({1, 10, 50, 100, 200, len(ref)} & set(range(1, len(ref) + 1))):
            print(f"step {step:5d}: {ref[step - 1]:.8f} / {ours[step - 1]:.8f}  "
                  f"difference {abs(ref[step - 1] - ours[step - 1]):.1e}")
        print(f"largest weight difference after {len(ref)} steps: {diverged['max_weight_difference']:.2e} "
              f"(largest weight {diverged['max_weight']:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps({"paths": rows, "token_layouts": layouts, "compile": compiled,
                                               "divergence": diverged, "floor": floor}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
