"""The Snakemake workflow: config validation, dry-runs of every shipped config, lint."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import copy_workflow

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


def planned_cells(output: str) -> dict[str, int]:
    """Evaluation cells planned per experiment (from each job's output path)."""
    cells: dict[str, int] = {}
    for line in output.splitlines():
        parts = line.strip().split("/")
        if line.strip().startswith("output: results/eval/") and len(parts) > 2:
            cells[parts[2]] = cells.get(parts[2], 0) + 1
    return cells


def test_default_config_dry_run_plans_the_whole_study(workdir):
    proc = snakemake("-n", "all", cwd=workdir)
    counts = job_counts(proc.stdout)
    assert counts["train"] == 6 * 3 and counts["train_state_policy"] == 3
    assert planned_cells(proc.stdout) == {"main": 6 * 3 * 3, "layout": 4 * 2, "knockout": 2 * 3, "frame": 3}
    assert counts["evaluate"] == 54 + 8 + 6 + 3
    assert counts["verify_manifest"] == 1 and counts["analyze"] == 1


def test_smoke_config_dry_run_runs_every_rule_and_experiment(workdir):
    proc = snakemake("-n", "all", "--configfile", "config/smoke.yaml", cwd=workdir)
    rules = {"demos", "manifest", "verify_manifest", "cache", "vision_features", "train", "train_state_policy",
             "evaluate", "analyze"}
    assert rules <= set(job_counts(proc.stdout))
    assert set(planned_cells(proc.stdout)) == {"main", "frame", "layout", "knockout"}


def test_one_main_cell_is_one_job(workdir):
    cell = "results/eval/main/f0/seed1/task4.jsonl"
    proc = snakemake("-n", cell, cwd=workdir)
    assert planned_cells(proc.stdout) == {"main": 1}


def test_rules_read_the_vocabulary_from_the_registries():
    """No list of conditions, state policies, experiments or knockout modes outside the library."""
    from geocond.conditions import CONDITIONS
    from geocond.experiments import KNOCKOUT_MODES
    from geocond.policies import STATE_POLICIES

    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())
    assert "enum" not in schema["definitions"]["condition"]
    for path in [ROOT / "Snakefile", *sorted((ROOT / "workflow/rules").glob("*.smk"))]:
        text = path.read_text()
        for name in [*CONDITIONS, *STATE_POLICIES, *KNOCKOUT_MODES]:
            assert f'"{name}"' not in text and f"'{name}'" not in text, (path, name)


def test_a_new_condition_is_one_registry_entry(tmp_path):
    """Add a condition to a copy of the library and dry-run a study that uses it: nothing else changes."""
    import os
    import shutil

    src = tmp_path / "src"
    shutil.copytree(ROOT / "src", src, ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
    conditions = src / "geocond/conditions.py"
    text = conditions.read_text()
    closing = "    )\n}"
    entry = '        Condition("c3", "tokens", "g_t raw (6-d concat)", "new control", token_features="g"),\n'
    assert closing in text
    conditions.write_text(text.replace(closing, entry + closing, 1))
    workdir = copy_workflow(tmp_path)
    override = write_config(tmp_path, study={"conditions": ["c0", "c3"], "seeds": [0], "tasks": [0]},
                            analysis={"records_dir": None, "baseline": "c0", "contrasts": [["c3", "c0"]]})
    env = {**os.environ, "PYTHONPATH": str(src)}
    proc = subprocess.run([*SNAKEMAKE, "-n", "all", "--configfile", override], cwd=workdir, capture_output=True,
                          text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "results/train/c3/seed0/policy" in proc.stdout
    assert "results/eval/main/c3/seed0/task0.jsonl" in proc.stdout


def test_paper_config_dry_run_uses_official_demos_and_paper_sizes(tmp_path, workdir):
    demos = tmp_path / "libero_spatial"
    demos.mkdir()
    for name in ("a_demo.hdf5", "b_demo.hdf5"):
        (demos / name).write_bytes(b"placeholder: a dry-run only checks that inputs exist")
    override = write_config(tmp_path, data={"official_dir": str(demos)})
    proc = snakemake("-n", "-p", "all", "--configfile", "config/paper.yaml", override, cwd=workdir)
    counts = job_counts(proc.stdout)
    assert "demos" not in counts  # official files replace the scripted expert
    assert counts["train"] == 18 and planned_cells(proc.stdout)["main"] == 54
    assert "--n-train 35 --n-heldout 10" in proc.stdout
    assert '"steps":3000' in proc.stdout and '"batch_size":32' in proc.stdout


def test_supplied_records_run_only_the_analysis(tmp_path, workdir):
    (tmp_path / "recs").mkdir()
    (tmp_path / "recs" / "main.jsonl").write_text("{}\n")
    override = write_config(tmp_path, analysis={"records_dir": str(tmp_path / "recs"), "baseline": "c0", "contrasts": []})
    counts = job_counts(snakemake("-n", "all", "--configfile", override, cwd=workdir).stdout)
    assert counts == {"all": 1, "analyze": 1}


def analyze_command(output: str) -> str:
    """The shell command of the analyze job in a ``-n -p`` dry-run."""
    lines = [line for line in output.splitlines() if "geocond analyze " in line]
    assert len(lines) == 1, output
    return lines[0]


def test_analyze_reads_the_training_summaries_of_the_study_runs(workdir):
    cmd = analyze_command(snakemake("-n", "-p", "results/analysis/summary.json", cwd=workdir).stdout)
    training = cmd.split("--training ")[1].split(" >")[0].split()
    config = yaml.safe_load((workdir / "config/config.yaml").read_text())
    assert training == [f"results/train/{c}/seed{s}/summary.json"
                        for c in config["study"]["conditions"] for s in config["study"]["seeds"]]
    assert "--contrast c1 f0 --contrast c2 f0 --contrast f0 f0-shuffled --contrast f0 b1" in cmd
    assert "--failed-run" not in cmd


def test_supplied_records_take_declared_failed_runs_and_no_contrasts(tmp_path, workdir):
    (tmp_path / "recs").mkdir()
    (tmp_path / "recs" / "main.jsonl").write_text("{}\n")
    override = write_config(tmp_path, analysis={"records_dir": str(tmp_path / "recs"), "baseline": "c0",
                                                "contrasts": [], "failed_runs": ["b1:0", "c2:1"]})
    cmd = analyze_command(snakemake("-n", "-p", "all", "--configfile", override, cwd=workdir).stdout)
    assert "--no-contrasts --failed-run b1:0 --failed-run c2:1" in cmd
    assert "--training" not in cmd  # supplied records come without training summaries


def test_config_default_contrasts_are_the_study_contrasts():
    from geocond.conditions import CONDITIONS, STUDY_CONTRASTS

    config = yaml.safe_load((ROOT / "config/config.yaml").read_text())
    assert [tuple(c) for c in config["analysis"]["contrasts"]] == list(STUDY_CONTRASTS)
    assert all(c in CONDITIONS for pair in STUDY_CONTRASTS for c in pair)


def test_smoke_dag_renders_with_graphviz(tmp_path, workdir):
    """README: `snakemake --dag | dot -Tpdf > dag.pdf`; scripts/install.sh provides dot."""
    dag = snakemake("all", "--dag", "--configfile", "config/smoke.yaml", cwd=workdir).stdout
    svg = tmp_path / "dag.svg"
    with svg.open("w") as fh:
        proc = subprocess.run(["dot", "-Tsvg"], input=dag, stdout=fh, stderr=subprocess.PIPE, text=True)
    assert proc.returncode == 0, proc.stderr
    text = svg.read_text()
    assert text.lstrip().startswith("<?xml") and "<svg" in text and text.rstrip().endswith("</svg>")
    for rule in ("demos", "train", "train_state_policy", "evaluate", "analyze", "all"):
        assert f">{rule}<" in text, rule


@pytest.mark.parametrize(
    "section, expected",
    [
        ({"analysis": {"records_dir": None, "baseline": "c0", "contrasts": [], "failed_runs": ["b1"]}},
         "failed_runs"),  # not CONDITION:SEED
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
