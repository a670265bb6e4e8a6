"""The experiments registry: every entry's cells lie on the tasks its evaluation jobs cover, and an
entry names the workflow config keys of its cells instead of reading the config itself."""

import dataclasses
from pathlib import Path

import pytest
import yaml

from geocond.experiments import EXPERIMENTS
from geocond.workflow_config import config_tasks, config_value, experiment_cells, experiment_tasks

ROOT = Path(__file__).resolve().parents[1]


def shipped_config(profile: str) -> dict:
    config = yaml.safe_load((ROOT / "config/config.yaml").read_text())
    if profile != "config/config.yaml":
        from snakemake.utils import update_config

        update_config(config, yaml.safe_load((ROOT / profile).read_text()))
    return config


@pytest.mark.parametrize("profile", ["config/config.yaml", "config/smoke.yaml"])
def test_every_cell_of_an_experiment_is_on_a_task_of_its_jobs(profile):
    config = shipped_config(profile)
    for name, exp in EXPERIMENTS.items():
        tasks = experiment_tasks(config, name)
        assert tasks == config_tasks(config, exp.tasks_key) and tasks, name
        # every (policy, seed) the experiment evaluates is one job over exactly these tasks
        by_job: dict[tuple, list[int]] = {}
        for policy, seed, task in experiment_cells(config, name):
            by_job.setdefault((policy, seed), []).append(task)
        assert by_job and all(job_tasks == tasks for job_tasks in by_job.values()), name


def test_a_single_task_key_is_a_list_of_one():
    assert config_tasks({"frame": {"task": 4}}, "frame.task") == [4]
    assert config_tasks({"layout": {"tasks": [0, 4]}}, "layout.tasks") == [0, 4]


def test_entries_hold_config_keys_not_config_readers():
    """Each key an entry names is a key of the shipped config; its only function is episode_variant."""
    config = shipped_config("config/config.yaml")
    for exp in EXPERIMENTS.values():
        keys = [exp.policies_key, exp.seeds_key, exp.tasks_key, exp.variants_key, exp.n_states_key]
        for key in filter(None, keys):
            config_value(config, key)  # a KeyError names a key the config lacks
        functions = [f.name for f in dataclasses.fields(exp) if callable(getattr(exp, f.name))]
        assert functions == ["episode_variant"], (exp.name, functions)
