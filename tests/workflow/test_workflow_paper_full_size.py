"""The paper profile end to end at full size on CPU, with a tiny budget (config/paper-fullsize.yaml).

The host is the real Qwen3.5-0.8B architecture with random weights, loaded from a local checkpoint
folder laid out as a download (`geocond checkpoint`); the demonstrations are scripted-expert demos
written in LIBERO's official layout (`geocond demos --layout official`) and read through
`data.source: official`. Every size is the paper's (bf16, 128 px through the real vision tower,
LoRA on the real modules, 7 previous actions); only the budget shrinks. About 15 minutes on two
cores, one job at a time (docs/benchmarks.md): `pytest -m slow tests/workflow/test_workflow_paper_full_size.py`.
"""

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

CONFIGS = ("config/paper.yaml", "config/paper-fullsize.yaml")
ROOT = Path(__file__).resolve().parents[2]


def merged_config(workdir: Path) -> dict:
    """config.yaml <- paper.yaml <- paper-fullsize.yaml, merged as Snakemake merges config files."""
    from snakemake.utils import update_config

    config = yaml.safe_load((workdir / "config/config.yaml").read_text())
    for name in CONFIGS:
        update_config(config, yaml.safe_load((workdir / name).read_text()))
    return config


def run(args, cwd, timeout=None):
    # Rules and these commands call the `geocond` console script of the interpreter running the tests.
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run(args, cwd=cwd, capture_output=True, text=True, env=env, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, args))} failed:\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc


def official_demo_path(config: dict, task: int) -> Path:
    from geocond.data.hdf5 import spatial_task_names

    return Path(config["data"]["official_dir"]) / f"{spatial_task_names()[task]}_demo.hdf5"


def test_full_size_overlay_keeps_the_papers_sizes_and_plans_every_rule(tmp_path):
    """Fast: the overlay changes only the budget, and a dry-run plans every rule of the study."""
    workdir = copy_workflow(tmp_path)
    config = merged_config(workdir)
    paper = yaml.safe_load((workdir / "config/paper.yaml").read_text())
    assert config["backbone"]["dtype"] == paper["backbone"]["dtype"] == "bfloat16"
    assert config["sim"]["camera_size"] == paper["sim"]["camera_size"] == 128
    default = yaml.safe_load((workdir / "config/config.yaml").read_text())
    assert config["policy"] == {**default["policy"], **paper["policy"]} and config["data"]["source"] == "official"
    assert config["study"]["conditions"] == ["c0", "c1", "c2", "f0", "f0-shuffled", "b1"]
    folder = workdir / config["data"]["official_dir"]
    folder.mkdir(parents=True)
    for task in config["study"]["tasks"]:
        (workdir / official_demo_path(config, task)).write_bytes(b"placeholder: a dry-run only checks inputs exist")
    counts = job_counts(run([sys.executable, "-m", "snakemake", "-n", "all", "--configfile", *CONFIGS], workdir).stdout)
    n_tasks = len(config["study"]["tasks"])
    assert counts["train"] == 6 and counts["train_state_policy"] == 3
    assert counts["cache"] == counts["vision_features"] == n_tasks
    # one evaluation job per (experiment, policy, seed, task) cell: main with fit, frame, layout, knockout
    assert counts["evaluate_main"] == 6 * n_tasks
    assert counts["evaluate"] == len(config["knockout"]["conditions"]) * len(config["knockout"]["seeds"]) * n_tasks
    assert counts["evaluate_frame"] == 3
    assert counts["evaluate_layout"] == len(config["layout"]["conditions"]) * len(config["layout"]["tasks"])


@pytest.fixture(scope="module")
def full_size_run(tmp_path_factory):
    workdir = copy_workflow(tmp_path_factory.mktemp("paper-full-size"))
    config = merged_config(workdir)
    run(["geocond", "checkpoint", "--arch", "qwen3.5-0.8b", "--out", config["backbone"]["source"]], workdir)
    for task in config["study"]["tasks"]:
        run(["geocond", "demos", "--layout", "official", "--task", str(task), "--n", str(config["data"]["demos_per_task"]),
             "--camera-size", str(config["sim"]["camera_size"]), "--out", str(official_demo_path(config, task))], workdir)
    run([sys.executable, "-m", "snakemake", "-j1", "all", "--configfile", *CONFIGS], workdir)
    return workdir, config


def records(folder: Path) -> list[dict]:
    return [json.loads(line) for p in sorted(folder.rglob("*.jsonl")) for line in p.read_text().splitlines() if line]



@pytest.mark.slow
@pytest.mark.sim
def test_every_experiment_ran_every_cell_on_the_bf16_checkpoint(full_size_run):
    from geocond.experiments import EXPERIMENTS
    from geocond.workflow_config import experiment_cells, experiment_n_states, experiment_variants

    workdir, config = full_size_run
    for name in EXPERIMENTS:
        got = records(workdir / "results/eval" / name)
        n_states = experiment_n_states(config, name) or config["data"]["n_heldout"]
        cells = experiment_cells(config, name)
        assert len(got) == len(cells) * max(1, len(experiment_variants(config, name))) * n_states, name
        assert {(r["condition"], r["seed"], r["task"]) for r in got} == set(cells), name
    main = records(workdir / "results/eval/main")
    assert {r["condition"] for r in main} == set(config["study"]["conditions"])
    for r in main + records(workdir / "results/eval/knockout"):
        assert r["error"] is None and r["steps"] == config["sim"]["max_steps"], r
        assert r["eval_settings"]["backbone"]["source"] == config["backbone"]["source"]
        assert r["eval_settings"]["backbone"]["dtype"] == "bfloat16" and r["eval_settings"]["sim"]["camera_size"] == 128
    summary = json.loads((workdir / "results/analysis/summary.json").read_text())
    assert set(summary["main"]["conditions"]) == set(config["study"]["conditions"])


@pytest.mark.slow
@pytest.mark.sim
def test_every_condition_trained_the_papers_parameters_on_real_vision_features(full_size_run):
    import h5py

    from geocond.model.params import PAPER_COUNTS

    workdir, config = full_size_run
    for condition in config["study"]["conditions"]:
        summary = json.loads((workdir / f"results/train/{condition}/seed0/summary.json").read_text())
        assert summary["trainable_parameters"] == PAPER_COUNTS[condition], condition
        assert summary["steps"] == config["train"]["steps"] and summary["batch_size"] == config["train"]["batch_size"]
        saved = json.loads((workdir / f"results/train/{condition}/seed0/policy/config.json").read_text())
        assert saved["backbone"]["source"] == config["backbone"]["source"] and saved["policy"] == condition
        assert saved["config"]["vision_dim"] == 768 and saved["config"]["prev_action_steps"] == 7
        assert saved["trainable_parameters"] == PAPER_COUNTS[condition]
    for task in config["study"]["tasks"]:
        with h5py.File(workdir / f"results/data/cache/task{task}.h5", "r") as cache:
            assert cache.attrs["camera_size"] == 128
            demo = next(k for k in cache if k.startswith("demo_"))
            assert cache[demo]["images/agentview"].shape[1:] == (128, 128, 3)
            assert cache[demo].attrs["init_state_id"] == -1  # official demos: the scene came from model_file
        with h5py.File(workdir / f"results/data/vision/task{task}.h5", "r") as vision:
            assert vision.attrs["vision_dim"] == 768
            assert all(g["vision"].shape[1] == 2 * 768 for g in vision["episodes"].values())


@pytest.mark.slow
@pytest.mark.sim
def test_a_saved_policy_reloads_on_the_checkpoint_with_its_tokenizer(full_size_run):
    import torch

    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.factory import load_policy
    from geocond.model.tokenizer import HFTokenizer

    workdir, config = full_size_run
    loaded = load_policy(workdir / "results/train/f0/seed0/policy",
                         BackboneConfig(source=str(workdir / config["backbone"]["source"]), dtype="bfloat16"))
    assert isinstance(loaded.tokenizer.impl, HFTokenizer)
    text = loaded.backbone.text
    assert text.config.hidden_size == 1024 and len(text.layers) == 24
    assert next(text.parameters()).dtype == torch.bfloat16
    ids, _ = loaded.tokenizer.encode(json.loads((workdir / "results/data/manifest.json").read_text())["tasks"]["0"]["instruction"])
    assert 5 < ids.shape[1] < 40  # BPE ids, not bytes


@pytest.mark.slow
@pytest.mark.sim
def test_every_heavy_job_has_time_and_peak_memory_within_the_budget(full_size_run):
    import pandas as pd

    workdir, _ = full_size_run
    tsvs = sorted((workdir / "results/benchmarks").rglob("*.tsv"))
    stages = {p.relative_to(workdir / "results/benchmarks").parts[0] for p in tsvs}
    assert {"data", "train", "eval"} <= stages
    for tsv in tsvs:
        row = pd.read_csv(tsv, sep="\t").iloc[-1]
        assert row["s"] > 0 and 0 < row["max_rss"] < 10_000, tsv  # MB: one job at a time fits a 24 GiB machine
    print(run([sys.executable, str(ROOT / "bench/stage_times.py"), "results/benchmarks"], workdir).stdout)
