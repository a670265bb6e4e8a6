"""bench/bench_rollout.py on a short horizon: every setting timed, queries as open_loop_steps says."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

pytestmark = pytest.mark.sim


def test_rollout_bench_times_each_setting_and_queries_an_open_loop_policy_once_per_chunk(tmp_path):
    import bench_rollout

    out = tmp_path / "rollout.json"
    assert bench_rollout.main(["--rounds", "1", "--steps", "17", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["median_s_per_step"]) == {"open_loop_steps 1", "open_loop_steps 8", "physics only"}
    assert all(v > 0 for v in result["median_s_per_step"].values())
    assert result["policy_queries_per_episode"] == {"open_loop_steps 1": 17, "open_loop_steps 8": 3}
