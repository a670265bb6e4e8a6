"""Job start-up (issue 9): the jobs that need neither the simulator nor the host import none of the
heavy libraries, and bench/bench_startup.py times jobs and reports them in its table's structure.

Each job runs as a real ``geocond`` command in a fresh process (the bench's probe), on inputs the
bench builds; no wall-clock time is asserted."""

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import bench_startup as bench  # noqa: E402

# What a job without simulator and host must not pay for (statsmodels: the statistics are scipy's).
FORBIDDEN = ("torch", "transformers", "peft", "libero", "robosuite", "mujoco", "statsmodels")
LIGHT_JOBS = [job for job in bench.JOBS if job.kind == "light"]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("startup")
    bench.build_light_inputs(root)
    return root


def _command(argv) -> str:
    return " ".join(argv[:2]) if argv[0] == "manifest" else argv[0]


def test_every_command_the_workflow_rules_run_is_benchmarked():
    rules = "".join(p.read_text() for p in sorted((ROOT / "workflow/rules").glob("*.smk")))
    commands = {_command(m.split()) for m in re.findall(r'"geocond ([a-z-]+(?: [a-z]+)?)', rules)}
    assert "analyze" in commands and "manifest verify" in commands
    assert commands <= {_command(j.argv) for j in bench.JOBS}
    assert {_command(j.argv) for j in LIGHT_JOBS} == {"manifest verify", "manifest make", "analyze", "trajectories"}


@pytest.mark.parametrize("job", LIGHT_JOBS, ids=lambda j: j.name)
def test_jobs_without_simulator_or_host_import_no_torch_transformers_simulator_or_statsmodels(job, inputs):
    result = bench.time_job(job, ROOT / "src", inputs)
    assert not result["marker_reached"]  # ran to its end (exit status 0, checked by time_job)
    assert not set(result["imported"]) & set(FORBIDDEN), result["imported"]


def test_probe_stops_a_job_when_its_marker_is_first_called(inputs):
    job = bench.Job("manifest verify until the check", ("manifest", "verify", "light/manifest.json"),
                    "geocond.data.manifest:verify_manifest")
    result = bench.time_job(job, ROOT / "src", inputs)
    assert result["marker_reached"] and result["seconds"] > 0


def test_bench_rows_and_table_hold_both_trees_medians_and_their_ratio(inputs):
    job = LIGHT_JOBS[0]
    rows = bench.measure([job], {"before": ROOT / "src", "after": ROOT / "src"}, inputs, repeats=2, log=lambda s: None)
    (row,) = rows
    assert row["job"] == job.name and row["until"] == "end" and row["command"].startswith("geocond manifest verify")
    for label in ("before", "after"):
        assert len(row[label]["runs_s"]) == 2 and all(s > 0 for s in row[label]["runs_s"])
        assert row[label]["median_s"] == pytest.approx(sum(row[label]["runs_s"]) / 2)
    assert bench.speedup(row) == pytest.approx(row["before"]["median_s"] / row["after"]["median_s"])
    header, line = bench.format_table(rows, ["before", "after"]).splitlines()
    assert header.split()[:6] == ["job", "until", "before", "s", "after", "s"]
    assert line.startswith(job.name) and line.split()[3:6] == [f"{row['before']['median_s']:.2f}",
                                                              f"{row['after']['median_s']:.2f}",
                                                              f"{bench.speedup(row):.2f}"]
