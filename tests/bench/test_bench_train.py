"""bench/bench_train.py at tiny sizes: both code paths timed on the same batches, parts add up;
every token layout timed; both paths trained from the same start."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_train_bench_times_each_part_under_both_code_paths(tmp_path):
    out = tmp_path / "train.json"
    proc = subprocess.run([sys.executable, str(ROOT / "bench/bench_train.py"), "--conditions", "c2", "--batches", "2",
                           "--steps", "1", "--warmup", "1", "--min-len", "20", "--max-len", "24", "--layout-batch", "2",
                           "--diverge", "2", "--json", str(out)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "ref/geocond" in proc.stdout
    result = json.loads(out.read_text())
    (row,) = result["paths"]
    layouts = {(r["instruction_tokens"], r["open_loop_steps"]) for r in result["token_layouts"]}
    assert layouts == {(90, 1), (90, 8), (18, 1), (18, 8)}
    assert all(r["step_s"] > 0 for r in result["token_layouts"])
    assert set(row["paths"]) == {"reference", "geocond"} and row["speedup"] > 0
    for m in row["paths"].values():
        assert m["step"] == pytest.approx(m["forward"] + m["backward"] + m["optimizer"], rel=1e-6)
        assert 0 < m["delta_rule_forward"] < m["forward"]
    diverged = result["divergence"]
    assert diverged["steps"] == 2 and all(len(c) == 2 for c in diverged["l1"].values())
    assert diverged["l1"]["reference"][0] == pytest.approx(diverged["l1"]["geocond"][0], abs=1e-5)
