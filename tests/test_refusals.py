"""Refusals and messages of a hostile but fair user's cases (docs/reliability.md, "Refused at the
workflow's start", "Refused when read", "Bounded settings", "Messages that name what exists"):
a supplied records folder inside the workflow's outputs or with names Snakemake reads specially,
a record or manifest that contradicts itself, a saved policy whose weights or label are not its
own, negative seeds and sizes beyond their bounds, records split on more than newlines, and flag
hints for flags a command does not have."""

from __future__ import annotations

import copy
import json
import os
import re
import shutil
from pathlib import Path

import pytest
import yaml
from snakemake.utils import update_config, validate

from fixtures.analysis_records import good, grid, invalid_placement, write
from fixtures.workflow_runs import snakemake, write_config
from geocond.cli import build_parser
from geocond.cli import main as cli_main
from geocond.errors import InputError
from geocond.workflow_config import config_problems

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = ROOT / "workflow/schemas/config.schema.yaml"
DEFAULT = yaml.safe_load((ROOT / "config/config.yaml").read_text())


def merged(*overrides: dict) -> dict:
    config = copy.deepcopy(DEFAULT)
    for override in overrides:
        update_config(config, copy.deepcopy(override))
    return config


def supplied(folder) -> dict:
    return merged({"analysis": {"records_dir": str(folder), "baseline": "c0", "contrasts": []}})


# ---- analysis.records_dir: outside the workflow's outputs, names Snakemake reads as written -----
@pytest.mark.parametrize("inside", ["results/analysis", "results/eval/main", "results", "."])
def test_records_dir_overlapping_the_workflows_outputs_is_refused_naming_the_field_the_folder_and_the_output(
        tmp_path, monkeypatch, inside):
    """Inside results/ (where every rule writes), or a folder holding it: Snakemake would delete or
    remake the records as the rules' outputs."""
    monkeypatch.chdir(tmp_path)
    folder = tmp_path / inside
    folder.mkdir(parents=True, exist_ok=True)
    write(folder / "main.jsonl", grid())
    (problem,) = config_problems(supplied(inside), output_roots=["results"])
    assert problem.startswith(f"config analysis.records_dir: {inside!r}")
    assert f"{tmp_path / 'results'}" in problem and "rule" in problem and "outside" in problem
    # a folder beside results/ is the user's own
    (tmp_path / "records").mkdir()
    write(tmp_path / "records" / "main.jsonl", grid())
    assert config_problems(supplied("records"), output_roots=["results"]) == []


def test_records_dir_inside_results_stops_the_run_before_any_job_and_keeps_the_records(workdir):
    records = workdir / "results/analysis/records"
    records.mkdir(parents=True)
    write(records / "main.jsonl", grid())
    before = (records / "main.jsonl").read_bytes()
    override = write_config(workdir, analysis={"records_dir": "results/analysis/records", "baseline": "c0",
                                               "contrasts": []})
    proc = snakemake("-n", "all", "--configfile", override, cwd=workdir, check=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0 and "config analysis.records_dir: 'results/analysis/records'" in out, out
    assert "Job stats" not in out  # stopped before any job was planned
    assert (records / "main.jsonl").read_bytes() == before


def test_every_output_the_workflow_plans_lies_under_the_output_roots_the_check_is_given(workdir):
    """The roots the start-up check compares records_dir with (common.smk's RESULTS) hold every
    output, log and benchmark of every job of the smoke profile, which runs every rule."""
    common = (ROOT / "workflow/rules/common.smk").read_text()
    assert "output_roots=[RESULTS]" in common
    proc = snakemake("-n", "all", "--configfile", "config/smoke.yaml", cwd=workdir)
    paths = [p for line in proc.stdout.splitlines() for kind in ("output: ", "log: ", "benchmark: ")
             if line.strip().startswith(kind) for p in line.strip().removeprefix(kind).split(", ")]
    assert len(paths) > 50
    assert all(p.startswith("results/") for p in paths), [p for p in paths if not p.startswith("results/")]


SPECIAL_NAMES = {
    "{task}.jsonl": "{",  # a wildcard: WildcardError
    "cell}.jsonl": "}",
    "<results>.jsonl": "<",  # a path variable: read as results.jsonl, another file
    "<x>.jsonl": "<",  # an undefined one: UndefinedPathvarException
    "{seed}/main.jsonl": "{",  # in a folder's name too
}


@pytest.mark.parametrize("name", SPECIAL_NAMES)
def test_a_records_file_name_snakemake_reads_specially_is_refused_naming_the_file_and_the_characters_allowed(
        tmp_path, name):
    path = tmp_path / "records" / name
    path.parent.mkdir(parents=True)
    write(path, grid())
    write(tmp_path / "records" / "fine name (1).jsonl", grid(seeds=(2,)))
    (problem,) = config_problems(supplied(tmp_path / "records"))
    assert problem.startswith("config analysis.records_dir:") and repr(str(path)) in problem
    assert SPECIAL_NAMES[name] in problem and "any character but" in problem and "valid UTF-8" in problem


def test_a_records_file_name_that_is_not_utf8_is_refused_naming_the_file(tmp_path):
    folder = tmp_path / "records"
    folder.mkdir()
    with open(os.path.join(bytes(folder), b"cell\xff.jsonl"), "w") as fh:
        fh.write(json.dumps(good()) + "\n")
    (problem,) = config_problems(supplied(folder))
    assert "cell\\udcff.jsonl" in problem and "not valid UTF-8" in problem


def test_a_records_file_name_snakemake_reads_specially_stops_the_run_with_the_check_not_a_wildcard_error(
        tmp_path, workdir):
    for name, error in (("{task}.jsonl", "WildcardError"), ("<x>.jsonl", "UndefinedPathvarException")):
        folder = tmp_path / f"records-{len(name)}"
        folder.mkdir()
        write(folder / name, grid())
        override = write_config(tmp_path, analysis={"records_dir": str(folder), "baseline": "c0", "contrasts": []})
        proc = snakemake("-n", "all", "--configfile", override, cwd=workdir, check=False)
        out = proc.stdout + proc.stderr
        assert proc.returncode != 0 and error not in out, out
        assert f"config analysis.records_dir: file {str(folder / name)!r}" in out, out


# ---- records: a success cannot have an impossible placement; lines end at newlines only ---------
def test_a_successful_layout_record_whose_placement_is_invalid_is_refused_naming_file_line_and_field(tmp_path):
    from geocond.records import load_records

    disp = {"requested_cm": 10, "direction": [0.7, 0.7], "achieved_m": 0.0, "achieved_xy_m": [0.0, 0.0],
            "valid": False, "attempts": 4, "reasons": ["object interpenetrates another object"]}
    layout = dict(experiment="layout", shift_cm=10, displacement=disp)
    made = invalid_placement(10, 0, 1)  # as the rollout writes one: a failure with its error
    f = write(tmp_path / "r.jsonl", [made, good(episode=0, **layout)])  # episode 0: a success
    assert load_records([write(tmp_path / "ok.jsonl", [made])])[0].extra["displacement"]["valid"] is False
    with pytest.raises(InputError, match=re.escape(f"{f}:2: field 'displacement.valid' is false but 'success' "
                                                   "is true")):
        load_records([f])
    # Without an error, a failed impossible placement contradicts itself too: the rollout records why.
    write(f, [good(episode=1, **layout)])
    with pytest.raises(InputError, match=re.escape(f"{f}:1: field 'displacement.valid' is false but 'error' is "
                                                   "not set")):
        load_records([f])
    write(f, [good(episode=1, **{**layout, "displacement": {**disp, "valid": "no"}})])
    with pytest.raises(InputError, match=re.escape(f"{f}:1: field 'displacement.valid' must be a boolean")):
        load_records([f])


@pytest.mark.parametrize("separator", ["\u2028", "\u2029", "\x85"])
def test_a_valid_record_holding_a_unicode_line_separator_in_a_string_loads(tmp_path, separator):
    from geocond.records import load_records

    rec = good(error=None, note=f"first{separator}second")
    f = tmp_path / "r.jsonl"
    f.write_text(json.dumps(rec, ensure_ascii=False) + "\n" + json.dumps(good(episode=1)) + "\r\n",
                 encoding="utf-8")
    first, second = load_records([f])
    assert first.extra["note"] == f"first{separator}second" and second.episode == 1
    assert second.source == f"{f}:2"


# ---- manifests: state ids within the task's initial states -------------------------------------
@pytest.fixture
def manifest(tmp_path, monkeypatch):
    import numpy as np

    from fixtures.demos import write_fake
    from geocond.data.manifest import make_manifest

    monkeypatch.chdir(tmp_path)
    write_fake(tmp_path / "demos" / "task0.hdf5", 0, 6, np.random.default_rng(1))
    make_manifest(["demos/task0.hdf5"], 3, 5, seed=0, out="m.json")
    return tmp_path / "m.json"


def edit(path: Path, change) -> None:
    m = json.loads(path.read_text())
    change(m["tasks"]["0"])
    path.write_text(json.dumps(m))


@pytest.mark.parametrize("field, index, state", [("heldout_init_states", 0, 50), ("heldout_init_states", 4, 1000),
                                                 ("train_init_states", 1, 50)])
def test_a_state_id_outside_the_tasks_initial_states_is_refused_wherever_the_manifest_is_read(
        manifest, capsys, field, index, state):
    from geocond.data.manifest import load_manifest

    edit(manifest, lambda t: t[field].__setitem__(index, state))
    expected = f"entry tasks['0']: field '{field}' holds [{state}], outside the task's initial states 0..49"
    with pytest.raises(InputError, match=re.escape(expected)):
        load_manifest(manifest)  # the one reader: evaluate, cache, train and verify all use it
    assert cli_main(["manifest", "verify", str(manifest)]) == 2
    assert expected in capsys.readouterr().err


def test_manifest_verify_refuses_a_task_whose_n_init_states_is_not_its_demo_files(manifest, capsys):
    """Raising n_init_states does not make an out-of-range state valid: the demo file says 50."""
    from geocond.data.manifest import load_manifest

    def widen(task):
        task["n_init_states"] = 1000
        task["heldout_init_states"][0] = 999

    edit(manifest, widen)
    load_manifest(manifest)  # in range of what the manifest says
    assert cli_main(["manifest", "verify", str(manifest)]) == 2
    assert "task 0: field 'n_init_states' is 1000 but demos/task0.hdf5 has 50 initial states" in capsys.readouterr().err
    edit(manifest, lambda t: t.__setitem__("n_init_states", 0))
    with pytest.raises(InputError, match=r"field 'n_init_states' must be a whole number >= 1, got 0"):
        load_manifest(manifest)


# ---- saved policies: weights bound to their config, the label to its condition -----------------
@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """Saved f0 and f0-shuffled policies (seed 0), their weights of the same shapes."""
    import torch

    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.factory import create_policy, save_policy
    from geocond.policies import get_policy

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("policies")
    for name in ("f0", "f0-shuffled"):
        loaded = create_policy(get_policy(name), BackboneConfig("tiny"), 0, {}, {"proprio_dim": 8, "vision_dim": 32})
        with torch.no_grad():  # LoRA B and the gate start at zero: make the two differ
            for i, p in enumerate(q for q in loaded.model.parameters() if q.requires_grad):
                p.add_(0.01 * (i + 1) * (2 if name == "f0" else 3))
        loaded.rendering = {"camera_size": 32}
        save_policy(loaded, root / name)
    return root


def load(folder):
    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.model.factory import load_policy

    return load_policy(folder, BackboneConfig("tiny"))


def weight_files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*.safetensors"))


def test_a_saved_policy_records_the_sha256_of_each_of_its_weight_files(policies):
    from geocond.hashing import sha256_file

    folder = policies / "f0"
    saved = json.loads((folder / "config.json").read_text())
    assert weight_files(folder) == ["lora/adapter_model.safetensors", "model.safetensors"]
    assert saved["weights_sha256"] == {name: sha256_file(folder / name) for name in weight_files(folder)}
    assert load(folder).model.saved.weights_sha256 == saved["weights_sha256"]


@pytest.mark.parametrize("name", ["model.safetensors", "lora/adapter_model.safetensors"])
def test_a_policy_whose_weights_differ_from_their_recorded_sha256_is_refused_naming_the_file_and_both_hashes(
        policies, tmp_path, name):
    """f0-shuffled's weights copied into f0's folder, the same shapes: they no longer load as f0."""
    from geocond.hashing import sha256_file

    folder = tmp_path / "f0"
    shutil.copytree(policies / "f0", folder)
    shutil.copy(policies / "f0-shuffled" / name, folder / name)
    recorded, found = sha256_file(policies / "f0" / name), sha256_file(folder / name)
    with pytest.raises(InputError) as err:
        load(folder)
    message = str(err.value)
    assert message.startswith(f"{folder / name}: sha256 {found}") and f"config.json records {recorded}" in message
    assert "retrain" in message


def test_a_policy_folder_with_a_weight_file_its_config_does_not_record_is_refused(policies, tmp_path):
    folder = tmp_path / "f0"
    shutil.copytree(policies / "f0", folder)
    shutil.copy(folder / "model.safetensors", folder / "extra.safetensors")
    with pytest.raises(InputError, match=re.escape(f"{folder / 'extra.safetensors'}: a weight file that "
                                                   f"{folder / 'config.json'} does not record")):
        load(folder)


def test_a_policy_folder_whose_label_differs_from_its_condition_is_refused(policies, tmp_path):
    folder = tmp_path / "f0"
    shutil.copytree(policies / "f0", folder)
    saved = json.loads((folder / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**saved, "policy": "f0-shuffled"}))
    with pytest.raises(InputError, match=re.escape(
            f"{folder / 'config.json'}: field 'policy' is 'f0-shuffled' (condition 'f0-shuffled') but field "
            "'config.condition' is 'f0'")):
        load(folder)


def test_a_policy_saved_without_weight_hashes_is_refused_saying_to_retrain_it(policies, tmp_path):
    folder = tmp_path / "f0"
    shutil.copytree(policies / "f0", folder)
    saved = json.loads((folder / "config.json").read_text())
    del saved["weights_sha256"]
    (folder / "config.json").write_text(json.dumps(saved))
    with pytest.raises(InputError, match=r"missing field\(s\) \['weights_sha256'\].*retrain it"):
        load(folder)


# ---- seeds and sizes: refused by the schema and by --settings alike ----------------------------
def schema_problem(config: dict) -> str:
    from snakemake.exceptions import WorkflowError

    with pytest.raises(WorkflowError) as err:
        validate(copy.deepcopy(config), str(SCHEMA))
    return str(err.value)


SEEDS = [{"data": {"split_seed": -3}}, {"train": {"shuffle_seed": -1}}, {"backbone": {"seed": -1}},
         {"study": {"seeds": [0, -1]}}, {"frame": {"seed": -2}}, {"layout": {"seed": -1}},
         {"knockout": {"seeds": [-1]}}, {"frame": {"train": {"shuffle_seed": -5}}},
         {"condition_overrides": {"f0": {"train": {"shuffle_seed": -1}}}}]


@pytest.mark.parametrize("override", SEEDS, ids=lambda o: json.dumps(o))
def test_a_negative_seed_is_refused_by_the_schema(override):
    assert "is less than the minimum of 0" in schema_problem(merged(override))


@pytest.mark.parametrize("section, field", [("backbone", "seed"), ("train", "shuffle_seed")])
def test_a_negative_seed_in_settings_is_refused_naming_the_field(section, field):
    from geocond.settings import RunSettings

    with pytest.raises(InputError, match=rf"{section} config: field '{field}' must be a whole number >= 0 "
                                         rf"\(.+\); got -3"):
        RunSettings({section: {field: -3}})


@pytest.mark.parametrize("argv", [["manifest", "make", "--demos", "d.hdf5", "--n-train", "1", "--n-heldout", "1",
                                   "--out", "m.json", "--seed", "-3"],
                                  ["train", "--seed", "-1"], ["evaluate", "--seed", "-1"],
                                  ["checkpoint", "--seed", "-1"], ["demos", "--seed", "-1"]])
def test_a_negative_seed_on_the_command_line_is_refused_before_anything_runs(argv, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli_main(argv)
    assert exit_.value.code == 2
    assert "argument --seed: expected a whole number >= 0, got -" in capsys.readouterr().err


def test_make_manifest_refuses_a_negative_split_seed_naming_it(tmp_path):
    from geocond.data.manifest import make_manifest

    with pytest.raises(InputError, match=r"manifest: --seed -3: expected a whole number >= 0"):
        make_manifest([tmp_path / "none.hdf5"], 1, 1, seed=-3)


SIZES = [({"train": {"steps": 10**26}}, "100000000000000000000000000 is greater than the maximum of 10000000"),
         ({"train": {"batch_size": 5000}}, "greater than the maximum of 1024"),
         ({"frame": {"train": {"steps": 10**8}}}, "greater than the maximum"),
         ({"sim": {"camera_size": 100000}}, "100000 is greater than the maximum of 1024"),
         ({"sim": {"max_steps": 10**9}}, "greater than the maximum of 10000"),
         ({"sim": {"max_steps": -1}}, "-1 is less than the minimum of 1"),
         ({"sim": {"settle_steps": 10**6}}, "greater than the maximum of 10000"),
         ({"videos": {"size": 4096}}, "greater than the maximum of 1024"),
         ({"data": {"n_heldout": 1000}}, "greater than the maximum of 50"),
         ({"fit": {"n_states": 51}}, "greater than the maximum of 50"),
         ({"frame": {"n_states": 60}}, "greater than the maximum of 50")]


@pytest.mark.parametrize("override, expected", SIZES, ids=lambda o: json.dumps(o) if isinstance(o, dict) else "")
def test_a_size_beyond_its_bound_is_refused_by_the_schema(override, expected):
    assert expected in schema_problem(merged(override))


@pytest.mark.parametrize("section, field, value, expected", [
    ("train", "steps", 10**26, "must be a whole number in 1..10000000"),
    ("train", "steps", 1e26, "must be a whole number in 1..10000000"),
    ("train", "batch_size", 5000, "must be a whole number in 1..1024"),
    ("sim", "camera_size", 100000, "must be a whole number in 1..1024"),
    ("sim", "max_steps", -1, "must be a whole number in 1..10000"),
    ("sim", "max_steps", 10**9, "must be a whole number in 1..10000"),
])
def test_a_size_beyond_its_bound_in_settings_is_refused_at_once_naming_the_field_and_why(section, field, value,
                                                                                          expected):
    from geocond.settings import RunSettings, parse_settings

    sections = parse_settings(json.dumps({section: {field: value}}), {"train", "sim", "backbone", "policy"})
    with pytest.raises(InputError, match=rf"{section} config: field '{field}' {re.escape(expected)} \(.{{20,}}\)"):
        RunSettings(sections)  # when --settings is parsed, before any model or simulator


def schema_field(section: str, field: str) -> dict:
    schema = yaml.safe_load(SCHEMA.read_text())
    if section == "train":
        return schema["definitions"]["train"]["properties"][field]
    return schema["properties"][section]["properties"][field]


# Every profile of config/, with the profiles it is merged over (config/README.md, "Profiles").
SHIPPED_PROFILES = {"config.yaml": [], "smoke.yaml": [], "cpu-study.yaml": [],
                    "cpu-study-powered.yaml": ["cpu-study.yaml"], "paper.yaml": [],
                    "paper-fullsize.yaml": ["paper.yaml"]}


def test_the_schema_and_the_settings_bound_each_size_and_seed_alike_each_saying_why_and_every_profile_is_within():
    from geocond.model.configuration_backbone import BackboneConfig
    from geocond.sim.configuration import SimConfig
    from geocond.train.configuration import TrainConfig

    checked = 0
    for section, cls in (("train", TrainConfig), ("sim", SimConfig), ("backbone", BackboneConfig)):
        for field, bound in cls.bounds.items():
            declared = schema_field(section, field)
            assert declared.get("maximum") == bound.maximum, (section, field)
            assert declared.get("minimum", bound.minimum) >= bound.minimum, (section, field)
            assert len(bound.why) > 20, (section, field)
            if bound.maximum is not None:
                assert "at most" in declared["description"], (section, field)  # the schema says why too
            checked += 1
    assert checked >= 9
    assert set(SHIPPED_PROFILES) == {p.name for p in (ROOT / "config").glob("*.yaml")}
    for profile, bases in SHIPPED_PROFILES.items():
        config = merged(*(yaml.safe_load((ROOT / "config" / p).read_text()) for p in [*bases, profile]))
        validate(config, str(SCHEMA))
        assert config_problems(config) == [], profile


# ---- flag hints name flags that exist ----------------------------------------------------------
def option_strings(command: str) -> set[str]:
    subparsers = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    return {s for action in subparsers.choices[command]._actions for s in action.option_strings}


@pytest.mark.parametrize("command", ["analyze", "trajectories", "videos"])
def test_every_flag_a_name_check_suggests_exists_in_that_commands_parser(tmp_path, capsys, command):
    records = write(tmp_path / "cell.jsonl", [good(cond="C1")])  # a typo of c1
    assert cli_main([command, str(records), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "field 'condition' is 'C1', not a registered name" in err
    suggested = set(re.findall(r"--[a-z][a-z-]+", err)) - {"--out"}
    assert suggested <= option_strings(command), (suggested, err)
    if command == "analyze":
        assert suggested == {"--allow-unknown-names"}
