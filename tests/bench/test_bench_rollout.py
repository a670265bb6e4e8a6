"""bench/bench_rollout.py on a short horizon: every setting timed, queries as open_loop_steps says."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.sim


def test_rollout_bench_times_each_setting_and_queries_an_open_loop_policy_once_per_chunk(tmp_path):
    out = tmp_path / "rollout.json"
    proc = subprocess.run([sys.executable, str(ROOT / "bench/bench_rollout.py"), "--rounds", "1", "--steps", "9",
                           "--json", str(out)], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert set(result["median_s_per_step"]) == {"open_loop_steps 1", "open_loop_steps 8", "physics only"}
    assert all(v > 0 for v in result["median_s_per_step"].values())
    # 9 steps: a whole 8-step chunk, then one query for the last step
    assert result["policy_queries_per_episode"] == {"open_loop_steps 1": 9, "open_loop_steps 8": 2}
