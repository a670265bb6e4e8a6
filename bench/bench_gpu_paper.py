"""GPU check of the paper profile: the real Qwen3.5-0.8B dimensions with random weights on CUDA.

For each condition (default c0 and f0: the plain host and the decay-gate hooks) and each kernel
mode it reports

* ``train_step_s``: wall time of one training step as the trainer takes it
  (:func:`geocond.train.loop.optimization_step` on a batch drawn by the trainer's own
  ``EpisodeBatcher`` and moved to the device: forward, event-weighted L1, backward, clipping,
  AdamW), median over ``--steps`` after ``--warmup``; batch ``train.batch_size`` of
  ``config/paper.yaml`` (32) whole episodes of ``--min-len``..``--max-len`` control steps (150-220:
  LIBERO-Spatial demonstrations and the 220-step limit), right-padded to the batch's longest;
* ``peak_mem_gib``: peak GPU memory allocated during those steps (``torch.cuda.max_memory_allocated``;
  on CPU the process's peak RSS);
* ``stream_step_s``: one closed-loop ``policy.step`` (B = 1) at step ``--stream-t`` of an episode,
  GDN state and KV cache kept, median over ``--stream-steps``;
* ``flops``: the FLOPs of one training step, forward and backward, trainable and frozen: every
  ``nn.Linear`` call counted by a forward hook (2 x tokens x in x out; backward adds the input
  gradient where the input needs one and the weight gradient where the weight trains), the gate
  adapter's projection, and the weightless cores (causal attention; the gated delta rule in its
  recurrent form, 6 d_k d_v per token and head), backward = 2 x forward for those; counted on the
  first warm-up batch (``counted_batch``: its sequences, instruction tokens and control steps);
* ``flop_bound_s`` = total FLOPs / the GPU's peak dense bf16 rate (:data:`PEAK_BF16_TFLOPS`, or
  ``--peak-tflops``), ``step_over_bound`` = measured step / bound (>= 1; 1 = at peak), ``mfu`` = its
  inverse.

Kernel modes (each in its own process, because transformers binds the kernels when it imports
the model): ``torch``: transformers' reference PyTorch gated delta rule and causal conv
(``fla`` and ``causal_conv1d`` made unimportable); ``fla``: flash-linear-attention's Triton kernels
(and ``causal_conv1d`` when installed), run only where the ``fla`` package is importable.

    python bench/bench_gpu_paper.py                                   # CUDA, both kernel modes
    python bench/bench_gpu_paper.py --peak-tflops 989.4 --json out.json
    python bench/bench_gpu_paper.py --device cpu --arch tiny --batch 2 --min-len 6 --max-len 10 \\
        --steps 2 --warmup 1 --stream-t 8 --stream-steps 2            # the test's CPU run
    python bench/bench_gpu_paper.py --peak-tflops-of "NVIDIA H100 PCIe"  # the rate it would assume

``--arch`` is any backbone source: a shipped architecture (random weights; instructions are
``--instruction-tokens`` random ids, about what Qwen's tokenizer gives for a LIBERO-Spatial
instruction) or a checkpoint folder (``geocond checkpoint``; its tokenizer is used).
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_CONFIG = ROOT / "config" / "paper.yaml"

# Peak dense (no sparsity) bf16 tensor-core rates, TFLOP/s, from NVIDIA's data sheets; the first
# entry whose key is in torch.cuda.get_device_name() applies (an H100 without PCIe/NVL is the SXM part).
PEAK_BF16_TFLOPS: tuple[tuple[str, float], ...] = (
    ("H200", 989.4),
    ("H100 NVL", 835.5),
    ("H100 PCIe", 756.5),
    ("H100", 989.4),
    ("A100", 312.0),
)
KERNEL_MODES = ("torch", "fla")
# The packages transformers' Qwen3.5 reaches for when they are installed (hub_kernels fallbacks).
KERNEL_PACKAGES = ("fla", "causal_conv1d")
FIELDS = ("kernels", "condition", "device", "batch", "tokens_per_step", "train_step_s", "peak_mem_gib",
          "stream_step_s", "flops", "flop_bound_s", "step_over_bound", "mfu", "peak_tflops")


def block_kernel_packages() -> None:
    """Makes the kernel packages unimportable (``import fla`` raises, ``find_spec`` says absent), so
    transformers binds its torch reference code. Call before transformers is imported."""
    for name in KERNEL_PACKAGES:
        sys.modules[name] = None


def peak_tflops_for(device_name: str) -> float | None:
    for key, rate in PEAK_BF16_TFLOPS:
        if key in device_name:
            return rate
    return None


def installed(package: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(package) is not None


def paper_profile(path: Path = PAPER_CONFIG) -> dict:
    """The paper profile's policy, train, backbone and sim sections."""
    import yaml

    return yaml.safe_load(path.read_text())


# ---------------------------------------------------------------------------------------------
# FLOPs
# ---------------------------------------------------------------------------------------------
class FlopCount:
    """FLOPs of one training step, split into forward/backward x trainable/frozen/core."""

    def __init__(self):
        self.counts = {f"{p}_{k}": 0 for p in ("fwd", "bwd") for k in ("trainable", "frozen", "core")}

    def add(self, kind: str, forward: int, backward: int) -> None:
        self.counts[f"fwd_{kind}"] += int(forward)
        self.counts[f"bwd_{kind}"] += int(backward)

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def as_dict(self) -> dict:
        return {**self.counts, "total": self.total}


def count_linear_flops(policy, run):
    """Run ``run()`` (one forward + backward) with a hook on every ``nn.Linear`` of ``policy``;
    returns a :class:`FlopCount` of the linear layers."""
    from torch import nn

    count = FlopCount()

    def hook(module, args, output):
        x = args[0]
        tokens = x.numel() // module.in_features
        f = 2 * tokens * module.in_features * module.out_features
        trains = module.weight.requires_grad
        backward = (f if x.requires_grad else 0) + (f if trains else 0)  # input grad, weight grad
        count.add("trainable" if trains else "frozen", f, backward)

    handles = [m.register_forward_hook(hook) for m in policy.modules() if isinstance(m, nn.Linear)]
    try:
        run()
    finally:
        for h in handles:
            h.remove()
    return count


def core_flops(text_config, batch: int, seq_len: int) -> int:
    """Forward FLOPs of the weightless cores for ``batch`` sequences of ``seq_len`` positions:
    causal attention (QK^T and AV) in the full-attention layers, the gated delta rule (recurrent
    form: read, update and query the d_k x d_v state) in the linear-attention layers."""
    total = 0
    n = int(seq_len)
    for kind in text_config.layer_types:
        if kind == "full_attention":
            pairs = n * (n + 1) // 2  # causal
            total += 2 * 2 * pairs * int(text_config.num_attention_heads) * int(text_config.head_dim)
        else:
            total += 6 * n * int(text_config.linear_num_value_heads) * int(text_config.linear_key_head_dim) \
                * int(text_config.linear_value_head_dim)
    return batch * total


def gate_flops(policy, batch: int, seq_len: int) -> int:
    """Forward FLOPs of the decay-gate adapter's projection (W g + b per GDN layer and head)."""
    gate = policy.gate
    if gate is None:
        return 0
    return 2 * batch * seq_len * gate.num_layers * gate.num_heads * gate.feature_dim


# ---------------------------------------------------------------------------------------------
# One kernel mode (a process of its own)
# ---------------------------------------------------------------------------------------------
class FixedLengthInstructions:
    """Instruction ids for a random-weight host: ``length`` ids per instruction, drawn from the text."""

    def __init__(self, vocab_size: int, length: int):
        self.vocab_size, self.length, self.pad_token_id = int(vocab_size), int(length), 0

    def ids(self, text: str) -> list[int]:
        import numpy as np

        rng = np.random.default_rng(list(text.encode()) or [0])
        return [int(i) for i in rng.integers(1, min(self.vocab_size, 248000), self.length)]


def random_episodes(n: int, min_len: int, max_len: int, vision_width: int, proprio_dim: int, seed: int = 0):
    """``n`` demonstrations of random content and LIBERO-like lengths (two gripper events each)."""
    import numpy as np

    from geocond.contracts import TrainingEpisode
    from geocond.features import FEATURE_DIMS

    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n):
        T = int(rng.integers(min_len, max_len + 1))
        actions = rng.uniform(-1, 1, (T, 7))
        actions[:, 6] = np.where((np.arange(T) > T // 3) & (np.arange(T) < 2 * T // 3), 1.0, -1.0)
        episodes.append(TrainingEpisode(
            episode_id=f"random_{i}", task=i % 3, instruction=f"instruction of task {i % 3}", actions=actions,
            proprio=rng.normal(size=(T, proprio_dim)).astype(np.float32),
            vision=rng.normal(size=(T, vision_width)).astype(np.float32),
            features={f: rng.normal(size=(T, d)).astype(np.float32) for f, d in FEATURE_DIMS.items()},
            valid=np.ones(T, bool)))
    return episodes


def synchronize(device) -> None:
    import torch

    if device.type == "cuda":
        torch.cuda.synchronize(device)


def peak_memory_gib(device) -> float:
    import resource

    import torch

    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**30
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


def bench_condition(condition: str, args, profile: dict, device) -> dict:
    import torch

    from geocond.model.backbone import load_backbone
    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.configuration_geocond import GeocondConfig
    from geocond.model.modeling_geocond import GeocondPolicy
    from geocond.model.tokenizer import InstructionTokenizer, load_tokenizer
    from geocond.train.batching import EpisodeBatcher
    from geocond.train.configuration import TrainConfig
    from geocond.train.loop import make_optimizer, optimization_step

    backbone = load_backbone(BackboneConfig(source=args.arch, dtype=args.dtype, seed=0))
    policy = GeocondPolicy(GeocondConfig(condition=condition, **(profile.get("policy") or {})), backbone)
    if policy.gate is not None:
        with torch.no_grad():
            policy.gate.scale.fill_(0.1)  # a live gate, as after training
    if backbone.folder is not None:
        tokenizer = load_tokenizer(backbone)
    else:
        tokenizer = InstructionTokenizer(FixedLengthInstructions(backbone.text_config.vocab_size, args.instruction_tokens))
    cfg = TrainConfig(**{**{k: v for k, v in (profile.get("train") or {}).items() if k != "threads"},
                         "batch_size": args.batch, "steps": max(1, args.warmup + args.steps)})
    pc = policy.config
    episodes = random_episodes(max(args.batch, 8), args.min_len, args.max_len, pc.num_cameras * pc.vision_dim,
                               pc.proprio_dim)
    batcher = EpisodeBatcher(episodes, condition, pc.chunk, tokenizer, cfg, torch.Generator().manual_seed(0),
                             prev_action_steps=pc.prev_action_steps)
    policy.to(device)
    policy.train()
    params, optimizer, scheduler = make_optimizer(policy, cfg)

    # Warm-up (the first also counts the FLOPs), then timed steps.
    flops, tokens = None, []
    for i in range(max(1, args.warmup)):
        batch = batcher.sample().to(device)
        if flops is None:
            B, T = batch.inputs.vision.shape[:2]
            L = batch.inputs.instruction_ids.shape[1]
            N = L + T
            flops = count_linear_flops(policy, functools.partial(optimization_step, policy, batch, params, optimizer, scheduler, cfg))
            g = gate_flops(policy, B, N)
            flops.add("trainable", g, g)  # the weights' gradient; the features need none
            c = core_flops(backbone.text_config, B, N)
            flops.add("core", c, 2 * c)
            flop_tokens = B * N
            counted = {"sequences": int(B), "instruction_tokens": int(L), "steps": int(T)}  # of that batch
        else:
            optimization_step(policy, batch, params, optimizer, scheduler, cfg)
    synchronize(device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        batch = batcher.sample().to(device)
        optimization_step(policy, batch, params, optimizer, scheduler, cfg)
        synchronize(device)
        times.append(time.perf_counter() - t0)
        tokens.append(int(batch.inputs.vision.shape[0] * (batch.inputs.instruction_ids.shape[1] + batch.inputs.vision.shape[1])))
    peak = peak_memory_gib(device)
    del optimizer, params, scheduler

    stream = stream_step_seconds(policy, args, device)
    step_s = statistics.median(times)
    # The bound is for the batch whose FLOPs were counted; scale it to the timed batches' tokens.
    per_token = flops.total / flop_tokens
    total = per_token * statistics.median(tokens)
    peak_tflops = args.peak_tflops
    if peak_tflops is None and device.type == "cuda":
        peak_tflops = peak_tflops_for(torch.cuda.get_device_name(device))
    bound = None if peak_tflops is None else total / (peak_tflops * 1e12)
    return {
        "kernels": args.kernels, "condition": condition, "device": device_name(device), "batch": args.batch,
        "tokens_per_step": int(statistics.median(tokens)), "train_step_s": step_s, "train_step_s_all": times,
        "peak_mem_gib": peak, "stream_step_s": stream,
        "flops": {**flops.as_dict(), "counted_tokens": flop_tokens, "counted_batch": counted, "per_token": per_token,
                  "per_step": total},
        "flop_bound_s": bound, "step_over_bound": None if bound is None else step_s / bound,
        "mfu": None if bound is None else bound / step_s, "peak_tflops": peak_tflops,
        "kernel_packages": {p: installed(p) for p in KERNEL_PACKAGES}, "versions": versions(),
        "dtype": args.dtype, "arch": args.arch, "lengths": [args.min_len, args.max_len],
    }


def stream_step_seconds(policy, args, device) -> float:
    """Median wall time of one ``policy.step`` at step ``--stream-t`` of an episode (B = 1)."""
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_streaming import make_inputs, window

    policy.eval()
    t, n = args.stream_t, args.stream_steps
    inp = make_inputs(policy, 1, t + n, args.instruction_tokens).to(device)
    times = []
    with torch.inference_mode():
        state = policy.start_episode(inp.instruction_ids)
        if t > 1:
            policy.step_batch(state, window(inp, 0, t - 1))
        for s in range(t - 1, t - 1 + n):
            synchronize(device)
            t0 = time.perf_counter()
            policy.step(state, window(inp, s, s + 1))
            synchronize(device)
            times.append(time.perf_counter() - t0)
    return statistics.median(times)


def versions() -> dict:
    from importlib import metadata

    out = {}
    for name in ("torch", "transformers", "flash-linear-attention", "causal-conv1d", "triton"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def device_name(device) -> str:
    import torch

    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    import platform

    return f"cpu ({platform.processor() or platform.machine()}, {torch.get_num_threads()} threads)"


def run_mode(args) -> list[dict]:
    """This process measures one kernel mode (``--kernels torch|fla``)."""
    if args.kernels == "torch":
        block_kernel_packages()
    import torch

    from geocond.settings import resolve_device

    device = resolve_device(args.device)
    if args.kernels == "fla" and not installed("fla"):
        raise SystemExit("bench_gpu_paper: --kernels fla, but the fla package is not importable")
    torch.manual_seed(0)
    profile = paper_profile()
    results = []
    for condition in args.conditions:
        results.append(bench_condition(condition, args, profile, device))
        gc.collect()  # the last condition's host (its hooks hold reference cycles) leaves the device
        if device.type == "cuda":
            torch.cuda.empty_cache()
    return results


# ---------------------------------------------------------------------------------------------
# Both modes and the report
# ---------------------------------------------------------------------------------------------
def _fmt(value, scale=1.0, digits=1) -> str:
    return "-" if value is None else f"{value * scale:.{digits}f}"


def print_table(results: list[dict], notes: list[str]) -> None:
    print(f"{'kernels':<7} {'cond':<5} {'batch':>5} {'tokens':>7} {'step ms':>9} {'peak GiB':>8} {'stream ms':>9} "
          f"{'FLOP/step':>10} {'bound ms':>9} {'step/bound':>10} {'MFU %':>6}")
    for r in results:
        print(f"{r['kernels']:<7} {r['condition']:<5} {r['batch']:>5} {r['tokens_per_step']:>7} "
              f"{_fmt(r['train_step_s'], 1e3):>9} {_fmt(r['peak_mem_gib'], 1, 2):>8} {_fmt(r['stream_step_s'], 1e3, 2):>9} "
              f"{r['flops']['per_step']:>10.3g} {_fmt(r['flop_bound_s'], 1e3, 2):>9} "
              f"{_fmt(r['step_over_bound'], 1, 1):>10} {_fmt(r['mfu'], 100, 1):>6}")
    if results:
        f = results[0]["flops"]
        print("FLOPs of one step (" + results[0]["condition"] + "): " + ", ".join(
            f"{k} {f[k]:.3g}" for k in ("fwd_trainable", "fwd_frozen", "fwd_core", "bwd_trainable",
                                                 "bwd_frozen", "bwd_core")))
        print(f"device: {results[0]['device']}; peak bf16 rate: "
              f"{_fmt(results[0]['peak_tflops'], 1, 1)} TFLOP/s")
    for n in notes:
        print(f"note: {n}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    profile = paper_profile()
    ap.add_argument("--device", default="cuda", help="torch device (cuda, cuda:N, cpu)")
    ap.add_argument("--arch", default="qwen3.5-0.8b", help="backbone source: shipped architecture or checkpoint folder")
    ap.add_argument("--dtype", default=profile["backbone"]["dtype"], help="frozen weights' dtype (paper: bfloat16)")
    ap.add_argument("--conditions", nargs="+", default=["c0", "f0"])
    ap.add_argument("--batch", type=int, default=int(profile["train"]["batch_size"]))
    ap.add_argument("--min-len", type=int, default=150, help="shortest episode (control steps)")
    ap.add_argument("--max-len", type=int, default=int(profile["sim"]["max_steps"]), help="longest episode")
    ap.add_argument("--steps", type=int, default=10, help="timed training steps")
    ap.add_argument("--warmup", type=int, default=3, help="untimed steps first (the first counts the FLOPs)")
    ap.add_argument("--stream-t", type=int, default=200, help="episode step at which streaming is timed")
    ap.add_argument("--stream-steps", type=int, default=20)
    ap.add_argument("--instruction-tokens", type=int, default=18)
    ap.add_argument("--peak-tflops", type=float, default=None,
                    help="the device's peak bf16 TFLOP/s (default: looked up by GPU name; none on CPU)")
    ap.add_argument("--peak-tflops-of", nargs="+", default=None, metavar="GPU_NAME",
                    help="print the peak bf16 TFLOP/s looked up for each GPU name (JSON; null: not in the table), and exit")
    ap.add_argument("--kernels", choices=("both", *KERNEL_MODES), default="both",
                    help="both: one process per mode (fla only where installed)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)  # one mode for "both": JSON only
    args = ap.parse_args(argv)
    if args.peak_tflops_of:
        print(json.dumps({name: peak_tflops_for(name) for name in args.peak_tflops_of}))
        return 0
    if args.min_len < 1 or args.max_len < args.min_len or args.batch < 1 or args.steps < 1 or args.stream_t < 1:
        ap.error("need 1 <= --min-len <= --max-len, --batch >= 1, --steps >= 1, --stream-t >= 1")
    if args.kernels != "both":  # one mode, in this process (what "both" runs per mode)
        if args.threads is not None:
            import torch

            torch.set_num_threads(args.threads)
        results, notes = run_mode(args), []
    else:
        results, notes = [], []
        modes = ["torch"]
        if not installed("fla"):
            notes.append("fla (flash-linear-attention) is not installed: only transformers' torch reference kernels ran")
        elif not args.device.startswith("cuda"):
            notes.append("fla's kernels are Triton GPU kernels: not run on CPU")
        else:
            modes.append("fla")
        for mode in modes:
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(tmp) / "mode.json"
                cmd = [sys.executable, __file__, *(argv if argv is not None else sys.argv[1:]), "--kernels", mode,
                       "--json", str(out), "--child"]
                proc = subprocess.run(cmd, env={**os.environ, "PYTHONUNBUFFERED": "1"})
                if proc.returncode != 0:
                    print(f"bench_gpu_paper: kernel mode {mode} failed (exit {proc.returncode})", file=sys.stderr)
                    return proc.returncode
                results += json.loads(out.read_text())["results"]
    report = {"results": results, "notes": notes}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    if not args.child:
        print_table(results, notes)
        print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
