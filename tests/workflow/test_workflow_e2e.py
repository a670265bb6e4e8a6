"""The smoke config end to end on the real simulator and the tiny host, then reruns and report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import copy_workflow
from fixtures.workflow_runs import job_counts

pytestmark = [pytest.mark.sim, pytest.mark.e2e]
SMOKE = "config/smoke.yaml"


def snakemake(workdir, *args, configfiles=(SMOKE,)):
    # Rules call the `geocond` console script of the interpreter running the tests.
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run([sys.executable, "-m", "snakemake", *args, "--configfile", *configfiles],
                          cwd=workdir, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, f"snakemake {' '.join(args)} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    workdir = copy_workflow(tmp_path_factory.mktemp("smoke"))
    proc = snakemake(workdir, "-j2", "all")
    (workdir / "smoke-run.out").write_text(proc.stdout + proc.stderr)
    return workdir


def read_records(folder: Path) -> list[dict]:
    return [json.loads(line) for p in sorted(folder.rglob("*.jsonl")) for line in p.read_text().splitlines() if line]


def test_smoke_run_analyses_the_records_it_produced(smoke_run, tmp_path):
    from geocond.analysis.run import run_analysis

    summary = json.loads((smoke_run / "results/analysis/summary.json").read_text())
    main = read_records(smoke_run / "results/eval/main")
    assert main and all(r["experiment"] == "main" for r in main)
    smoke = yaml.safe_load((smoke_run / SMOKE).read_text())
    assert len(main) == len(smoke["study"]["conditions"]) * len(smoke["study"]["seeds"]) * len(smoke["study"]["tasks"])
    for cond, stats in summary["main"]["conditions"].items():
        mine = [r for r in main if r["condition"] == cond]
        assert stats["n"] == len(mine) and stats["successes"] == sum(r["success"] for r in mine)
    assert set(summary["frame"]) == {"state-abs", "state-rel", "state-abs-mlp"}
    assert set(summary["layout"]) == {"c0", "f0"} and set(summary["knockout"]) == {"f0"}
    fit = read_records(smoke_run / "results/eval/fit")
    assert list(summary["fit"]["conditions"]) == smoke["study"]["conditions"]
    assert sum(c["n"] for c in summary["fit"]["conditions"].values()) == len(fit) == len(main)  # one own state per cell
    assert all(r["init_states_from"] == "train_demos" for r in fit)
    # The same numbers from the records and training summaries alone, without the workflow.
    contrasts = [tuple(c) for c in yaml.safe_load((smoke_run / "config/config.yaml").read_text())["analysis"]["contrasts"]]
    training = [smoke_run / f"results/train/{c}/seed{s}/summary.json"
                for c in smoke["study"]["conditions"] for s in smoke["study"]["seeds"]]
    run_analysis([smoke_run / "results/eval"], tmp_path / "again", baseline="c0", contrasts=contrasts,
                 training=training)
    assert json.loads((tmp_path / "again/summary.json").read_text()) == summary
    assert list(summary["training"]) == smoke["study"]["conditions"]
    for table in ("main", "cells", "sensitivity", "layout", "frame", "knockout", "fit", "training"):
        assert (smoke_run / f"results/analysis/tables/{table}.tex").is_file()
    train = json.loads((smoke_run / "results/train/f0/seed0/summary.json").read_text())
    assert train["steps"] == smoke["train"]["steps"] and "converged" in train


def test_finished_training_runs_leave_no_checkpoint_to_resume_from(smoke_run):
    summaries = sorted((smoke_run / "results/train").rglob("summary.json"))
    assert summaries and not sorted((smoke_run / "results/train").rglob("checkpoint.pt"))


def test_targeted_rerun_recomputes_only_that_cell_and_its_consumers(smoke_run):
    cell = "results/eval/main/f0/seed0/task0.jsonl"
    counts = job_counts(snakemake(smoke_run, "-n", "all", "--forcerun", cell).stdout)
    # its consumers: the analysis, the main videos (seed 0 is filmed) and main trajectory figures
    assert counts == {"evaluate_main": 1, "analyze": 1, "keep_last_good_analysis": 1, "all": 1, "videos": 1,
                      "trajectory_figures": 1}
    others = ["results/eval/main/c0/seed0/task0.jsonl", "results/eval/main/f0/seed0/task8.jsonl",
              "results/eval/fit/f0/seed0/task8.jsonl"]  # another policy's cell; the same policy's other task
    before = {f: (smoke_run / f).stat().st_mtime_ns for f in others}
    records = (smoke_run / cell).read_text()
    snakemake(smoke_run, "-j2", cell, "--forcerun", cell)
    assert {f: (smoke_run / f).stat().st_mtime_ns for f in others} == before
    # the one job reran (with its task's fit cell) and rolled the same episodes out again
    def without_wall_times(text):
        return [{k: v for k, v in json.loads(line).items() if k != "wall_s"} for line in text.splitlines()]
    again = (smoke_run / cell).read_text()
    assert again != records and without_wall_times(again) == without_wall_times(records)


def test_a_local_run_runs_every_evaluation_cell_as_a_job_of_its_own(smoke_run):
    """The rules' `group:` (for a cluster's --group-components) leaves a local run alone: no group
    jobs, one evaluate_main job per (condition, seed, task)."""
    output = (smoke_run / "smoke-run.out").read_text()
    study = yaml.safe_load((smoke_run / SMOKE).read_text())["study"]
    assert "Group job" not in output
    jobs = [line for line in output.splitlines() if line.startswith("Finished jobid: ") and "(Rule: evaluate_main)" in line]
    assert len(jobs) == len(study["conditions"]) * len(study["seeds"]) * len(study["tasks"])


def test_changing_one_conditions_settings_reruns_only_that_condition(smoke_run, tmp_path):
    override = tmp_path / "c1.yaml"
    override.write_text(yaml.safe_dump({"condition_overrides": {"c1": {"train": {"lr": 0.002}}}}))
    proc = snakemake(smoke_run, "-n", "all", configfiles=(SMOKE, str(override)))
    counts = job_counts(proc.stdout)
    tasks = yaml.safe_load((smoke_run / SMOKE).read_text())["study"]["tasks"]
    assert len(tasks) > 1 and counts == {"train": 1, "evaluate_main": len(tasks),  # its main and fit cell per task
                      "analyze": 1, "keep_last_good_analysis": 1, "all": 1,
                      "videos": 1, "trajectory_figures": 1}
    wildcards = [line.strip() for line in proc.stdout.splitlines() if line.strip().startswith("wildcards:")]
    assert wildcards and all("condition=c1," in w or "policy=c1," in w or w == "wildcards: experiment=main"
                             for w in wildcards), wildcards


def test_report_holds_tables_figures_training_curves_videos_and_trajectories(smoke_run):
    import re

    snakemake(smoke_run, "--report", "report.html")
    html = (smoke_run / "report.html").read_text(errors="replace")
    for name in ("stages.png", "frame.png", "main.html", "training.html", "curve.tsv", "c0_task0.png",
                 "f0-shuffled_task8.png", '"Videos"', '"Trajectories"'):
        assert name in html, name
    assert len(re.findall(r'"name": "episode\d+-(?:success|failure)\.html"', html)) == len(smoke_videos(smoke_run))


def smoke_videos(workdir) -> list[dict]:
    """What each video job found, per video (results/videos/<experiment>/videos.json)."""
    return [{**v, "path": p.parent / v["video"]} for p in sorted((workdir / "results/videos").glob("*/videos.json"))
            for v in json.loads(p.read_text())]


def test_the_filmed_episodes_are_the_configured_selection_and_replay_as_recorded(smoke_run):
    import imageio.v2 as imageio

    smoke = yaml.safe_load((smoke_run / SMOKE).read_text())
    study, layout, frame = smoke["study"], smoke["layout"], smoke["frame"]
    videos = smoke_videos(smoke_run)
    expected = (len(study["conditions"]) * len(study["tasks"]) + len(layout["shifts_cm"])
                + len(yaml.safe_load((smoke_run / "config/config.yaml").read_text())["frame"]["policies"])
                * len(frame["angles"]))
    assert len(videos) == expected
    assert all(v["check"] == [] and v["deviation_m"] == 0.0 for v in videos), videos
    with imageio.get_reader(videos[0]["path"], format="FFMPEG") as reader:
        assert len([f for f in reader]) == videos[0]["frames"]
