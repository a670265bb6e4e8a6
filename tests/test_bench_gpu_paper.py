"""bench/bench_gpu_paper.py: the paper profile's GPU check runs on CPU at tiny size; its FLOP count."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import bench_gpu_paper as bench  # noqa: E402

torch.set_num_threads(1)
TINY = ["--device", "cpu", "--arch", "tiny", "--batch", "2", "--min-len", "6", "--max-len", "10", "--steps", "2",
        "--warmup", "1", "--stream-t", "8", "--stream-steps", "2", "--threads", "1"]


def test_bench_runs_on_cpu_at_tiny_size_and_prints_every_field():
    proc = subprocess.run([sys.executable, str(ROOT / "bench/bench_gpu_paper.py"), *TINY, "--peak-tflops", "0.5"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[0].split()[:6] == ["kernels", "cond", "batch", "tokens", "step", "ms"]
    report = json.loads(lines[-1])
    assert [(r["kernels"], r["condition"]) for r in report["results"]][:2] == [("torch", "c0"), ("torch", "f0")]
    for r in report["results"]:
        assert set(bench.FIELDS) <= set(r)
        assert r["batch"] == 2 and r["device"].startswith("cpu") and r["peak_tflops"] == 0.5
        assert r["train_step_s"] > 0 and r["stream_step_s"] > 0 and r["peak_mem_gib"] > 0
        assert all(r["flops"][k] > 0 for k in ("fwd_trainable", "fwd_frozen", "fwd_core", "bwd_trainable",
                                               "bwd_frozen", "bwd_core"))
        assert r["flop_bound_s"] == pytest.approx(r["flops"]["per_step"] / 0.5e12)
        assert r["step_over_bound"] == pytest.approx(r["train_step_s"] / r["flop_bound_s"])
    if not bench.installed("fla"):
        assert any("fla" in n for n in report["notes"])


def test_linear_flops_are_two_per_weight_and_token_with_backward_where_gradients_flow():
    from torch import nn

    from geocond.model.backbone import BackboneConfig
    from geocond.model.policy import PolicyConfig, build_policy

    policy = build_policy(PolicyConfig(condition="c0"), BackboneConfig("tiny"))
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_streaming import make_inputs

    B, T, L = 2, 5, 4
    inputs = make_inputs(policy, B, T, L)
    count = bench.count_linear_flops(policy, lambda: policy(inputs))
    text = [m for m in policy.text.modules() if isinstance(m, nn.Linear)]
    frozen = sum(m.in_features * m.out_features for m in text if not m.weight.requires_grad)
    lora = sum(m.in_features * m.out_features for m in text if m.weight.requires_grad)
    own = {name: sum(m.in_features * m.out_features for m in mod.modules() if isinstance(m, nn.Linear))
           for name, mod in policy.own_modules().items()}
    c = count.counts
    assert c["fwd_frozen"] == 2 * B * (L + T) * frozen
    assert c["bwd_frozen"] == c["fwd_frozen"]  # input gradients only: every input depends on trainables
    assert c["fwd_trainable"] == 2 * B * (L + T) * lora + 2 * B * T * (own["input_proj"] + own["head"])
    # LoRA and the head: input and weight gradients; the input projection's input needs none
    assert c["bwd_trainable"] == 2 * c["fwd_trainable"] - 2 * B * T * own["input_proj"]


def test_core_flops_count_causal_attention_and_the_delta_rule_state():
    from geocond.model.backbone import architecture_config

    tc = architecture_config("qwen3.5-0.8b").text_config
    n_attn = tc.layer_types.count("full_attention")
    n_gdn = len(tc.layer_types) - n_attn
    assert (n_attn, n_gdn) == (6, 18)
    one = bench.core_flops(tc, 1, 1)
    assert one == n_attn * 4 * 8 * 256 + n_gdn * 6 * 16 * 128 * 128
    assert bench.core_flops(tc, 3, 10) == 3 * (n_attn * 4 * 55 * 8 * 256 + n_gdn * 6 * 10 * 16 * 128 * 128)


@pytest.mark.parametrize("name, rate", [("NVIDIA H100 80GB HBM3", 989.4), ("NVIDIA H100 PCIe", 756.5),
                                        ("NVIDIA H100 NVL", 835.5), ("NVIDIA H200", 989.4),
                                        ("NVIDIA A100-SXM4-80GB", 312.0), ("Tesla T4", None)])
def test_peak_bf16_rate_is_looked_up_by_gpu_name(name, rate):
    assert bench.peak_tflops_for(name) == rate
