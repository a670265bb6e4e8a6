"""bench/bench_gpu_paper.py: the paper profile's GPU check runs on CPU at tiny size; its FLOP count.

The bench runs as a user runs it (``python bench/bench_gpu_paper.py ...``), once for the module;
the FLOP counts it reports are checked against the tiny policy's layers, counted here."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench/bench_gpu_paper.py"
TINY = ["--device", "cpu", "--arch", "tiny", "--batch", "2", "--min-len", "6", "--max-len", "10", "--steps", "2",
        "--warmup", "1", "--stream-t", "8", "--stream-steps", "2", "--threads", "1"]
FIELDS = ("kernels", "condition", "device", "batch", "tokens_per_step", "train_step_s", "peak_mem_gib",
          "stream_step_s", "flops", "flop_bound_s", "step_over_bound", "mfu", "peak_tflops")


def bench(*args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def tiny_run():
    """The bench's printed lines and report (its last line) at tiny size on CPU."""
    lines = bench(*TINY, "--peak-tflops", "0.5").stdout.strip().splitlines()
    return lines, json.loads(lines[-1])


def c0_flops(report) -> tuple[dict, dict]:
    (c0,) = [r for r in report["results"] if r["kernels"] == "torch" and r["condition"] == "c0"]
    return c0["flops"], c0["flops"]["counted_batch"]


def test_bench_runs_on_cpu_at_tiny_size_and_prints_every_field(tiny_run):
    lines, report = tiny_run
    assert lines[0].split()[:6] == ["kernels", "cond", "batch", "tokens", "step", "ms"]
    assert [(r["kernels"], r["condition"]) for r in report["results"]][:2] == [("torch", "c0"), ("torch", "f0")]
    for r in report["results"]:
        assert set(FIELDS) <= set(r)
        assert r["batch"] == 2 and r["device"].startswith("cpu") and r["peak_tflops"] == 0.5
        assert r["train_step_s"] > 0 and r["stream_step_s"] > 0 and r["peak_mem_gib"] > 0
        assert all(r["flops"][k] > 0 for k in ("fwd_trainable", "fwd_frozen", "fwd_core", "bwd_trainable",
                                               "bwd_frozen", "bwd_core"))
        assert r["flop_bound_s"] == pytest.approx(r["flops"]["per_step"] / 0.5e12)
        assert r["step_over_bound"] == pytest.approx(r["train_step_s"] / r["flop_bound_s"])
    if importlib.util.find_spec("fla") is None:
        assert any("fla" in n for n in report["notes"])


def test_linear_flops_are_two_per_weight_and_token_with_backward_where_gradients_flow(tiny_run):
    from torch import nn

    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.configuration_geocond import GeocondConfig
    from geocond.model.factory import build_policy

    paper_policy = yaml.safe_load((ROOT / "config/paper.yaml").read_text())["policy"]
    policy = build_policy(GeocondConfig(condition="c0", **paper_policy), BackboneConfig("tiny"), meta=True)
    c, batch = c0_flops(tiny_run[1])
    B, T, L = batch["sequences"], batch["steps"], batch["instruction_tokens"]
    assert B == 2 and 6 <= T <= 10 and L > 0
    text = [m for m in policy.text.modules() if isinstance(m, nn.Linear)]
    frozen = sum(m.in_features * m.out_features for m in text if not m.weight.requires_grad)
    lora = sum(m.in_features * m.out_features for m in text if m.weight.requires_grad)
    own = {name: sum(m.in_features * m.out_features for m in mod.modules() if isinstance(m, nn.Linear))
           for name, mod in policy.own_modules().items()}
    assert c["fwd_frozen"] == 2 * B * (L + T) * frozen
    assert c["bwd_frozen"] == c["fwd_frozen"]  # input gradients only: every input depends on trainables
    assert c["fwd_trainable"] == 2 * B * (L + T) * lora + 2 * B * T * (own["input_proj"] + own["head"])
    # LoRA and the head: input and weight gradients; the input projection's input needs none
    assert c["bwd_trainable"] == 2 * c["fwd_trainable"] - 2 * B * T * own["input_proj"]


def test_core_flops_count_causal_attention_and_the_delta_rule_state(tiny_run):
    from geocond.model.backbone import architecture_config

    tc = architecture_config("tiny").text_config
    n_attn = tc.layer_types.count("full_attention")
    n_gdn = len(tc.layer_types) - n_attn
    assert n_attn > 0 and n_gdn > 0
    c, batch = c0_flops(tiny_run[1])
    B, N = batch["sequences"], batch["instruction_tokens"] + batch["steps"]
    attention = 2 * 2 * (N * (N + 1) // 2) * tc.num_attention_heads * tc.head_dim  # QK^T and AV, causal
    delta_rule = 6 * N * tc.linear_num_value_heads * tc.linear_key_head_dim * tc.linear_value_head_dim
    assert c["fwd_core"] == B * (n_attn * attention + n_gdn * delta_rule)
    assert c["bwd_core"] == 2 * c["fwd_core"]


def test_peak_bf16_rate_is_looked_up_by_gpu_name():
    rates = {"NVIDIA H100 80GB HBM3": 989.4, "NVIDIA H100 PCIe": 756.5, "NVIDIA H100 NVL": 835.5, "NVIDIA H200": 989.4,
             "NVIDIA A100-SXM4-80GB": 312.0, "Tesla T4": None}
    assert json.loads(bench("--peak-tflops-of", *rates).stdout) == rates
