"""Job start-up: the jobs that need neither the simulator nor the host import none of the
heavy libraries, and bench/bench_startup.py times jobs and reports them in its table's structure.

The bench and its probe (bench/startup_probe.py) run as a user runs them: each job a real
``geocond`` command in a fresh process, on inputs the bench builds; no wall-clock time is asserted."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench/bench_startup.py"
PROBE = ROOT / "bench/startup_probe.py"
REPORT_PREFIX = "GEOCOND-STARTUP "  # the probe's report line on stderr

# What a job without simulator and host must not pay for (statsmodels: the statistics are scipy's).
FORBIDDEN = ("torch", "transformers", "peft", "libero", "robosuite", "mujoco", "statsmodels")
LIGHT_COMMANDS = {"manifest verify", "manifest make", "analyze", "trajectories"}


def run(script: Path, *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, str(script), *args], cwd=cwd, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def light_jobs(tmp_path_factory):
    """The bench's rows of the light jobs on this tree alone, one run each, and the inputs it built."""
    root = tmp_path_factory.mktemp("startup")
    run(BENCH, "--jobs", "light", "--before", "none", "--repeats", "1", "--inputs", str(root / "inputs"),
        "--json", str(root / "light.json"))
    return json.loads((root / "light.json").read_text())["rows"], root / "inputs"


def _command(argv) -> str:
    return " ".join(argv[:2]) if argv[0] == "manifest" else argv[0]


def test_every_command_the_workflow_rules_run_is_benchmarked():
    rules = "".join(p.read_text() for p in sorted((ROOT / "workflow/rules").glob("*.smk")))
    commands = {_command(m.split()) for m in re.findall(r'"geocond ([a-z-]+(?: [a-z]+)?)', rules)}
    listed = [(line.split()[0], _command(line.split(" geocond ", 1)[1].split()))
              for line in run(BENCH, "--list").stdout.splitlines()]
    assert "analyze" in commands and "manifest verify" in commands
    assert commands <= {command for _, command in listed}
    assert {command for kind, command in listed if kind == "light"} == LIGHT_COMMANDS


def test_jobs_without_simulator_or_host_import_no_torch_transformers_simulator_or_statsmodels(light_jobs):
    rows, _ = light_jobs
    assert {_command(row["command"].split()[1:]) for row in rows} == LIGHT_COMMANDS
    for row in rows:
        assert row["until"] == "end" and not row["after"]["marker_reached"]  # ran to its end, exit status 0
        assert not set(row["after"]["imported"]) & set(FORBIDDEN), (row["job"], row["after"]["imported"])


def test_probe_stops_a_job_when_its_marker_is_first_called(light_jobs):
    _, inputs = light_jobs
    proc = run(PROBE, "--marker", "geocond.data.manifest:verify_manifest", "--heavy", "h5py", "--",
               "manifest", "verify", "light/manifest.json", cwd=inputs)
    (report,) = [json.loads(ln[len(REPORT_PREFIX):]) for ln in proc.stderr.splitlines() if ln.startswith(REPORT_PREFIX)]
    assert report["marker_reached"] and "manifest ok" not in proc.stdout  # stopped before the check
    assert run(PROBE, "--", "manifest", "verify", "light/manifest.json", cwd=inputs).stdout.strip().endswith("manifest ok")


def test_bench_rows_and_table_hold_both_trees_medians_and_their_ratio(tmp_path):
    out = tmp_path / "rows.json"
    printed = run(BENCH, "--jobs", "manifest verify", "--before-src", str(ROOT / "src"), "--repeats", "2",
                  "--json", str(out)).stdout.splitlines()
    (row,) = json.loads(out.read_text())["rows"]
    assert row["job"] == "manifest verify" and row["until"] == "end" and row["command"].startswith("geocond manifest verify")
    for label in ("before", "after"):
        assert len(row[label]["runs_s"]) == 2 and all(s > 0 for s in row[label]["runs_s"])
        assert row[label]["median_s"] == pytest.approx(sum(row[label]["runs_s"]) / 2)
    (header,) = [ln for ln in printed if ln.startswith("job ")]
    (line,) = [ln for ln in printed if ln.startswith("manifest verify ")]
    assert header.split()[:6] == ["job", "until", "before", "s", "after", "s"]
    before, after = row["before"]["median_s"], row["after"]["median_s"]
    assert line.split()[3:6] == [f"{before:.2f}", f"{after:.2f}", f"{before / after:.2f}"]


@pytest.mark.sim
@pytest.mark.slow  # builds inputs and starts the job cold and warm: ~95 s
def test_a_host_and_simulator_job_is_timed_with_a_warm_and_a_cold_scene_cache_against_its_target(tmp_path):
    out = tmp_path / "rows.json"
    printed = run(BENCH, "--jobs", "evaluate main c0 (tiny host)", "--before", "none", "--repeats", "1",
                  "--inputs", str(tmp_path / "inputs"), "--json", str(out)).stdout.splitlines()
    (row,) = json.loads(out.read_text())["rows"]
    assert row["target_s"] == 4.0 and row["after"]["marker_reached"] and row["cold"]["marker_reached"]
    # the warm runs load the scene the inputs' jobs stored; each cold run compiles and stores its own
    assert row["after"]["scene_stored"] == [False] and row["cold"]["scene_stored"] == [True]
    assert all(row[label]["cpu_median_s"] > 0 for label in ("after", "cold", "floor"))
    (header,) = [ln for ln in printed if ln.startswith("job ")]
    assert header.split()[2:6] == ["after", "s", "cold", "s"]
    (line,) = [ln for ln in printed if ln.startswith("start-up of evaluate main c0 (tiny host)")]
    warm = row["after"]["median_s"]
    assert f"{warm:.2f} s with a warm scene cache" in line and f"{row['cold']['median_s']:.2f} s cold" in line
    assert f"{row['floor']['median_s']:.2f} s to " in line
    assert line.endswith("target 4 s: met" if warm <= 4 else "target 4 s: not met")
