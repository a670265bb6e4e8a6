"""The workflow's own config checks (geocond.workflow_config), without Snakemake."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml
from snakemake.utils import update_config

from geocond.errors import InputError
from geocond.workflow_config import (
    SNAKEMAKE_INTERNALS,
    check_config,
    check_device,
    command_line_config,
    condition_settings,
    config_problems,
    experiment_cells,
    snakemake_internal,
    state_policy_settings,
    video_cells,
)

ROOT = Path(__file__).resolve().parents[2]
DEFAULT = yaml.safe_load((ROOT / "config/config.yaml").read_text())


def merged(*overrides: dict) -> dict:
    config = copy.deepcopy(DEFAULT)
    for override in overrides:
        update_config(config, override)
    return config


@pytest.mark.parametrize("profile", ["config/smoke.yaml", "config/cpu-study.yaml", "config/paper.yaml"])
def test_shipped_configs_have_no_problems(profile):
    assert config_problems(DEFAULT) == []
    assert config_problems(merged(yaml.safe_load((ROOT / profile).read_text()))) == []


@pytest.mark.parametrize(
    "override, key, expected",
    [
        # tasks outside the study: the manifest has no split for them
        ({"frame": {"task": 5}}, "config frame.task: 5", "study.tasks"),
        ({"layout": {"tasks": [0, 9]}}, "config layout.tasks: [9]", "study.tasks"),
        # diagnostics evaluate the study's own policies
        ({"layout": {"conditions": ["c0", "c1"]}, "study": {"conditions": ["c0", "f0"]},
          "knockout": {"conditions": ["f0"]}, "analysis": {"contrasts": []}}, "config layout.conditions: ['c1']",
         "study.conditions"),
        ({"layout": {"seed": 3}}, "config layout.seed: 3", "study.seeds"),
        ({"knockout": {"seeds": [0, 7]}}, "config knockout.seeds: [7]", "study.seeds"),
        ({"knockout": {"conditions": ["c2", "f0"]}}, "config knockout.conditions: ['c2']", "gate"),
        # the analysis compares conditions the records have
        ({"analysis": {"baseline": "state-abs"}}, "config analysis.baseline: 'state-abs'", "study.conditions"),
        ({"study": {"conditions": ["c0", "f0"]}, "layout": {"conditions": ["c0"]}, "knockout": {"conditions": ["f0"]},
          "analysis": {"contrasts": [["c0", "f0"], ["f0", "b1"]]}}, "config analysis.contrasts[1]: ['b1']",
         "study.conditions"),
        ({"analysis": {"contrasts": [["f0", "f0"]]}}, "config analysis.contrasts[0]", "two different conditions"),
        # what the data can give
        ({"data": {"demos_per_task": 4, "n_train": 5}}, "config data.n_train: 5", "n_train <= demos_per_task"),
        ({"data": {"demos_per_task": 45, "n_train": 45, "n_heldout": 10}}, "config data.n_train + data.n_heldout",
         "n_train + n_heldout <= 50"),
        ({"data": {"demos_per_task": 51}}, "config data.demos_per_task: 51", "<= 50"),
        ({"data": {"source": "official", "official_dir": "x", "n_heldout": 60}}, "config data.n_heldout: 60", "<= 50"),
        ({"frame": {"n_states": 5}}, "config frame.n_states: 5", "data.n_train = 4 training demonstrations"),
        # official files too: the frame diagnostic starts from its training demonstrations' first states
        ({"data": {"source": "official", "official_dir": "x", "n_train": 3}, "frame": {"n_states": 4}},
         "config frame.n_states: 4", "<= 3"),
        ({"fit": {"n_states": 5}}, "config fit.n_states: 5", "data.n_train = 4 training demonstrations"),
        # checkpoints on log steps, in every train section
        ({"train": {"log_every": 20, "checkpoint_every": 50}}, "config train.checkpoint_every: 50",
         "train.log_every (20)"),
        ({"frame": {"train": {"log_every": 30}}}, "config frame.train.checkpoint_every: 400",
         "frame.train.log_every (30)"),
        ({"condition_overrides": {"f0": {"train": {"checkpoint_every": 15}}}},
         "config condition_overrides.f0.train.checkpoint_every: 15", "multiple"),
        ({"policy": {"open_loop_steps": 9}}, "config policy.open_loop_steps: 9", "expected 1..chunk (8)"),
        ({"frame": {"policy": {"open_loop_steps": 9}}}, "config frame.policy.open_loop_steps: 9",
         "expected 1..chunk (8)"),
        ({"frame": {"angles": [0, 0.0, 45]}}, "config frame.angles: [0] repeated", "each angle_deg once"),
        ({"frame": {"angles": [0, float("nan")]}}, "config frame.angles: [nan] is not finite", "finite numbers"),
        ({"layout": {"shifts_cm": [5, float("inf")]}}, "config layout.shifts_cm: [inf]", "finite numbers"),
        ({"knockout": {"modes": ["zero", "zero"]}}, "config knockout.modes: ['zero'] repeated", "each knockout once"),
        ({"condition_overrides": {"c2": {"policy": {"chunk": 4}}}},
         "config condition_overrides.c2.policy.open_loop_steps: 8", "expected 1..chunk (4)"),
        # the policy's own configuration rules, as a training job builds it
        ({"policy": {"lora_targets": ["q_proj", "in_proj_a"]}}, "config policy.lora_targets:",
         "GDN decay projections ['in_proj_a']"),
        ({"condition_overrides": {"c1": {"policy": {"lora_targets": ["A_log"]}}}},
         "config condition_overrides.c1.policy.lora_targets:", "never adapted"),
        # names that must be registry entries
        ({"condition_overrides": {"c7": {"train": {"lr": 0.1}}}}, "config condition_overrides: ['c7']",
         "in geocond.conditions.CONDITIONS"),
        ({"frame": {"policies": ["state-abs", "state-polar"]}}, "config frame.policies: ['state-polar']",
         "STATE_POLICIES"),
        ({"knockout": {"modes": ["zero", "noise"]}}, "config knockout.modes: ['noise']", "KNOCKOUT_MODES"),
    ],
)
def test_each_problem_names_its_key_and_what_was_expected(override, key, expected):
    problems = config_problems(merged(override))
    assert len(problems) == 1, problems
    assert problems[0].startswith(key) and expected in problems[0], problems[0]


def test_supplied_records_may_name_any_registry_condition():
    recs = {"analysis": {"records_dir": "elsewhere", "baseline": "b1", "contrasts": [["c2", "c1"]]},
            "study": {"conditions": ["c0", "f0"]}, "layout": {"conditions": ["c0"]}, "knockout": {"conditions": ["f0"]}}
    assert config_problems(merged(recs)) == []
    recs["analysis"]["baseline"] = "c9"
    assert config_problems(merged(recs)) == ["config analysis.baseline: 'c9' is not in geocond.conditions.CONDITIONS "
                                             "(c0, c1, c2, f0, f0-shuffled, b1)"]


def test_every_problem_is_reported_at_once():
    config = merged({"frame": {"task": 5, "n_states": 9}, "train": {"log_every": 7}})
    with pytest.raises(InputError) as info:
        check_config(config)
    message = str(info.value)
    assert "3 problem(s)" in message
    for key in ("frame.task", "frame.n_states", "train.checkpoint_every"):
        assert f"config {key}:" in message


def test_command_line_values_are_read_as_yaml():
    entries = ["train={steps: 5, lr: 0.002}", "analysis={records_dir: null}", "device=cuda:0",
               "backbone={source: '123'}", "study={tasks: [0, 4]}", "sim="]
    assert command_line_config(entries) == {
        "train": {"steps": 5, "lr": 0.002}, "analysis": {"records_dir": None}, "device": "cuda:0",
        "backbone": {"source": "123"}, "study": {"tasks": [0, 4]}, "sim": None}


def test_command_line_value_that_is_not_yaml_is_left_to_snakemake():
    assert command_line_config(["train={steps: [5"]) == {}


def test_cpu_and_auto_need_no_cuda():
    check_device("cpu")
    check_device("auto")


def test_a_cuda_device_this_machine_lacks_names_the_key():
    import torch

    expected = "CUDA device" if torch.cuda.is_available() else "CUDA is not available"
    with pytest.raises(InputError, match=rf"config device: 'cuda:99' requested but .*{expected}"):
        check_device("cuda:99")
    if torch.cuda.is_available():
        check_device("cuda")
        check_device(f"cuda:{torch.cuda.device_count() - 1}")


# ---- what the rules read through this module ----------------------------------------------------
def test_videos_film_the_first_seed_of_main_the_first_layout_cell_and_every_frame_policy():
    s, layout = DEFAULT["study"], DEFAULT["layout"]
    assert video_cells(DEFAULT, "main") == [(c, s["seeds"][0], t) for c in s["conditions"] for t in s["tasks"]]
    assert video_cells(DEFAULT, "layout") == [(layout["conditions"][0], layout["seed"], layout["tasks"][0])]
    assert video_cells(DEFAULT, "frame") == experiment_cells(DEFAULT, "frame")
    assert video_cells(merged({"layout": {"conditions": []}}), "layout") == []


def test_a_condition_gets_the_shared_settings_with_its_overrides_and_no_threads():
    config = merged({"condition_overrides": {"c1": {"train": {"lr": 0.1}, "policy": {"chunk": 8}}}})
    c1, c0 = condition_settings(config, "c1"), condition_settings(config, "c0")
    assert c1["train"] == {**{k: v for k, v in DEFAULT["train"].items() if k != "threads"}, "lr": 0.1}
    assert c1["policy"] == {**DEFAULT["policy"], "chunk": 8} and c1["backbone"] == DEFAULT["backbone"]
    assert c0["train"]["lr"] == DEFAULT["train"]["lr"] and c0["policy"] == DEFAULT["policy"]
    assert "threads" not in state_policy_settings(config)["train"]


def test_the_state_policies_get_the_frame_sections_not_the_studys_policy_section():
    settings = state_policy_settings(merged({"policy": {"open_loop_steps": 4}}))
    assert settings["policy"] == DEFAULT["frame"]["policy"] == {"open_loop_steps": 8}
    assert settings["train"] == {k: v for k, v in DEFAULT["frame"]["train"].items() if k != "threads"}


# ---- Snakemake internals ------------------------------------------------------------------------
def declared_type(cls, name: str):
    """How ``cls`` declares ``name``: a dataclass field's annotated type, else the class attribute
    (a property); AttributeError where this Snakemake has neither."""
    import dataclasses
    import inspect
    import typing

    if dataclasses.is_dataclass(cls) and name in {f.name for f in dataclasses.fields(cls)}:
        return typing.get_type_hints(cls)[name]
    return inspect.getattr_static(cls, name)


@pytest.mark.parametrize("name", list(SNAKEMAKE_INTERNALS))
def test_the_snakemake_internals_the_workflow_reads_exist_in_the_installed_snakemake(name):
    """Fails on a Snakemake release that renames or moves one: upgrade the Snakefile with the pin."""
    import importlib

    importlib.import_module("snakemake.api")  # snakemake.workflow can only be imported after it
    from snakemake.workflow import Workflow

    owner = Workflow
    for part in name.split("."):
        owner = declared_type(owner, part)
    if name == "exec_mode":
        from snakemake_interface_executor_plugins.settings import ExecMode

        assert ExecMode.DEFAULT  # what the demonstration check compares it with


def test_a_missing_snakemake_internal_names_the_snakemake_version_and_the_attribute():
    from types import SimpleNamespace

    import snakemake
    from snakemake.exceptions import WorkflowError

    workflow = SimpleNamespace(config_settings=SimpleNamespace(), local_exec=False)
    assert snakemake_internal(workflow, "local_exec") is False
    with pytest.raises(WorkflowError, match=rf"Snakemake {snakemake.__version__} has no "
                                            r"workflow\.config_settings\.config_args"):
        snakemake_internal(workflow, "config_settings.config_args")
    with pytest.raises(WorkflowError, match=r"no workflow\.exec_mode"):
        snakemake_internal(workflow, "exec_mode")


def test_the_workflow_reads_snakemake_internals_only_through_the_helper():
    text = "\n".join(p.read_text() for p in [ROOT / "Snakefile", *sorted((ROOT / "workflow/rules").glob("*.smk"))])
    for name in SNAKEMAKE_INTERNALS:
        assert f"workflow.{name.split('.')[0]}" not in text, name
        assert f'workflow_internal("{name}")' in text, name
