"""The Snakemake workflow: config validation, dry-runs of every shipped config, lint."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = [sys.executable, "-m", "snakemake"]


def snakemake(*args, cwd=ROOT, check=True):
    proc = subprocess.run([*SNAKEMAKE, *args], cwd=cwd, capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake {' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}")
    return proc


def job_counts(output: str) -> dict[str, int]:
    counts, in_table = {}, False
    for line in output.splitlines():
        if line.startswith("job ") and "count" in line:
            in_table = True
            continue
        if in_table:
            parts = line.split()
            if len(parts) == 2 and parts[1].isdigit():
                if parts[0] == "total":
                    break
                counts[parts[0]] = int(parts[1])
    return counts


def write_config(tmp_path, **sections):
    path = tmp_path / "override.yaml"
    path.write_text(yaml.safe_dump(sections))
    return str(path)


def test_default_config_dry_run_plans_the_whole_study(workdir):
    proc = snakemake("-n", "all", cwd=workdir)
    counts = job_counts(proc.stdout)
    assert counts["train"] == 6 * 3
    assert counts["evaluate_main"] == 6 * 3 * 3
    assert counts["evaluate_layout"] == 4 * 2
    assert counts["evaluate_knockout"] == 2 * 3
    assert counts["train_state_policy"] == 3 and counts["evaluate_frame"] == 3
    assert counts["verify_manifest"] == 1 and counts["analyze"] == 1


def test_smoke_config_dry_run_runs_every_rule(workdir):
    counts = job_counts(snakemake("-n", "all", "--configfile", "config/smoke.yaml", cwd=workdir).stdout)
    rules = {"demos", "manifest", "verify_manifest", "cache", "vision_features", "train", "evaluate_main",
             "evaluate_layout", "evaluate_knockout", "train_state_policy", "evaluate_frame", "analyze"}
    assert rules <= set(counts)


def test_paper_config_dry_run_uses_official_demos_and_paper_sizes(tmp_path, workdir):
    demos = tmp_path / "libero_spatial"
    demos.mkdir()
    for name in ("a_demo.hdf5", "b_demo.hdf5"):
        (demos / name).write_bytes(b"placeholder: a dry-run only checks that inputs exist")
    override = write_config(tmp_path, data={"official_dir": str(demos)})
    proc = snakemake("-n", "-p", "all", "--configfile", "config/paper.yaml", override, cwd=workdir)
    counts = job_counts(proc.stdout)
    assert "demos" not in counts  # official files replace the scripted expert
    assert counts["train"] == 18 and counts["evaluate_main"] == 54
    assert "--n-train 35 --n-heldout 10" in proc.stdout
    assert '"steps":3000' in proc.stdout and '"batch_size":32' in proc.stdout


def test_supplied_records_run_only_the_analysis(tmp_path, workdir):
    (tmp_path / "recs").mkdir()
    (tmp_path / "recs" / "main.jsonl").write_text("{}\n")
    override = write_config(tmp_path, analysis={"records_dir": str(tmp_path / "recs"), "baseline": "c0", "contrasts": []})
    counts = job_counts(snakemake("-n", "all", "--configfile", override, cwd=workdir).stdout)
    assert counts == {"all": 1, "analyze": 1}


@pytest.mark.parametrize(
    "section, expected",
    [
        ({"train": {"step": 5}}, "step"),  # misspelt key
        ({"sim": {"max_steps": "many"}}, "max_steps"),  # wrong type
        ({"study": {"conditions": ["c9"], "seeds": [0], "tasks": [0]}}, "c9"),  # unknown condition
    ],
)
def test_invalid_config_stops_the_run_naming_the_key(tmp_path, workdir, section, expected):
    proc = snakemake("-n", "all", "--configfile", write_config(tmp_path, **section), cwd=workdir, check=False)
    assert proc.returncode != 0
    assert expected in proc.stdout + proc.stderr


def test_workflow_is_lint_clean():
    proc = snakemake("--lint", check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Congratulations, your workflow is in a good condition" in proc.stdout + proc.stderr
