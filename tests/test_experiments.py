"""The experiments registry: every entry's cells lie on the tasks its evaluation jobs cover."""

from pathlib import Path

import pytest
import yaml

from geocond.experiments import EXPERIMENTS, config_tasks

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("profile", ["config/config.yaml", "config/smoke.yaml"])
def test_every_cell_of_an_experiment_is_on_a_task_of_its_jobs(profile):
    config = yaml.safe_load((ROOT / "config/config.yaml").read_text())
    if profile != "config/config.yaml":
        from snakemake.utils import update_config

        update_config(config, yaml.safe_load((ROOT / profile).read_text()))
    for exp in EXPERIMENTS.values():
        tasks = exp.tasks(config)
        assert tasks == config_tasks(config, exp.tasks_key) and tasks, exp.name
        # every (policy, seed) the experiment evaluates is one job over exactly these tasks
        by_job: dict[tuple, list[int]] = {}
        for name, seed, task in exp.cells(config):
            by_job.setdefault((name, seed), []).append(task)
        assert by_job and all(job_tasks == tasks for job_tasks in by_job.values()), exp.name


def test_a_single_task_key_is_a_list_of_one():
    assert config_tasks({"frame": {"task": 4}}, "frame.task") == [4]
    assert config_tasks({"layout": {"tasks": [0, 4]}}, "layout.tasks") == [0, 4]
