"""The workflow config: the one module that knows its shape, its checks, and ``--config`` read as YAML.

The rules read their cells, variants and settings through the functions here (:func:`experiment_cells`,
:func:`video_cells`, :func:`condition_settings`, ...): the library's registries hold only names and
the config keys they come from (:mod:`geocond.experiments`).

The schema (workflow/schemas/config.schema.yaml) checks keys and types. :func:`check_config` checks
what a schema cannot say: names that must be registry entries, keys that must agree with each other
(a diagnostic's tasks, conditions and seeds are the study's), sizes the data can give, and the
settings' own rules, and a supplied records folder (``analysis.records_dir``) that Snakemake would
take for the rules' outputs or misread (:func:`records_dir_problems`). It reports every problem at
once, each naming its config key and what was expected. Every train and policy section a training run gets is built into the trainer's and the
policy's configuration dataclasses (:class:`geocond.train.configuration.TrainConfig`, the policy's
via :func:`geocond.model.saved_policy.policy_config`), so their own rules decide, as in the job.
:func:`check_device` checks ``device`` against the machine the jobs run on (it imports
torch, so only for a CUDA device).

:func:`command_line_config` reads ``snakemake --config KEY=VALUE`` the way a config file is read:
Snakemake types a top-level value itself but hands nested values over as strings, so
``--config train='{steps: 5}'`` would be ``{"steps": "5"}`` and ``records_dir: null`` the string
``"null"``. :func:`snakemake_internal` is the one way the Snakefile reads Snakemake internals that
are not its public API. No torch, no simulator: the Snakefile imports this module on every start.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path

from geocond.conditions import CONDITIONS
from geocond.data.hdf5 import LIBERO_SPATIAL_N_INIT_STATES
from geocond.errors import InputError
from geocond.experiments import EXPERIMENTS, KNOCKOUT_MODES, Cell
from geocond.model.policy_types import POLICY_TYPES
from geocond.model.saved_policy import policy_config
from geocond.policies import STATE_POLICIES, get_policy
from geocond.serialization import dataclass_from_dict
from geocond.settings import resolve_device
from geocond.train.configuration import TrainConfig


def command_line_config(entries: Iterable[str]) -> dict:
    """``KEY=VALUE`` entries as one config dict, each VALUE read as YAML (as in a config file).

    A value that is not valid YAML stays the text Snakemake made of it (its validation then names
    the key). A quoted YAML string stays a string: ``'{source: "123"}'``."""
    import yaml

    config: dict = {}
    for entry in entries:
        key, sep, text = str(entry).partition("=")
        if not sep:
            continue  # Snakemake rejects it before the Snakefile runs
        try:
            config[key] = yaml.safe_load(text) if text else None
        except yaml.YAMLError:
            continue
    return config


# ---- Snakemake internals ------------------------------------------------------------------------
# What the Snakefile reads of Snakemake beyond its public API (a release may rename or move any of
# these): ``workflow.<name>`` and why.
SNAKEMAKE_INTERNALS: dict[str, str] = {
    "config_settings.config_args": "the --config entries as given, read as YAML by command_line_config",
    "exec_mode": "which process reads the Snakefile: the demonstrations are checked in the main one only",
    "local_exec": "whether the jobs run on this machine: the CUDA device is checked only then",
}


def snakemake_internal(workflow, name: str):
    """``workflow.<name>`` for a name of :data:`SNAKEMAKE_INTERNALS`; where this Snakemake lacks it, a
    WorkflowError naming the Snakemake version and the attribute."""
    import snakemake
    from snakemake.exceptions import WorkflowError

    if name not in SNAKEMAKE_INTERNALS:
        raise ValueError(f"workflow.{name} is not in SNAKEMAKE_INTERNALS (the internals the tests check)")
    value = workflow
    for part in name.split("."):
        try:
            value = getattr(value, part)
        except AttributeError:
            raise WorkflowError(
                f"Snakemake {snakemake.__version__} has no workflow.{name} ({SNAKEMAKE_INTERNALS[name]}); the "
                "workflow reads it from the Snakemake pinned in requirements.txt: run it from the environment "
                "scripts/install.sh makes"
            ) from None
    return value


# ---- the config's shape: cells, variants, states, videos ---------------------------------------
def config_value(config: dict, key: str):
    """The value of a dotted key (``"layout.tasks"``)."""
    value = config
    for part in key.split("."):
        value = value[part]
    return value


def _as_list(value) -> list:
    return list(value) if isinstance(value, (list, tuple)) else [value]


def config_tasks(config: dict, key: str) -> list[int]:
    """The task list at a dotted key; a single task (``frame.task``) is a list of one."""
    return [int(t) for t in _as_list(config_value(config, key))]


def _grid(names, seeds, tasks) -> list[Cell]:
    return [(str(n), int(s), int(t)) for n in names for s in seeds for t in tasks]


def experiment_tasks(config: dict, experiment: str) -> list[int]:
    """The tasks of an experiment's cells (its entry's ``tasks_key``), in config order."""
    return config_tasks(config, EXPERIMENTS[experiment].tasks_key)


def experiment_cells(config: dict, experiment: str) -> list[Cell]:
    """(policy, seed, task) of every cell of an experiment: its policies x seeds x tasks, in config order."""
    exp = EXPERIMENTS[experiment]
    return _grid(_as_list(config_value(config, exp.policies_key)), _as_list(config_value(config, exp.seeds_key)),
                 experiment_tasks(config, experiment))


def experiment_variants(config: dict, experiment: str) -> list:
    """An experiment's variant values (empty: one unchanged rollout per initial state)."""
    key = EXPERIMENTS[experiment].variants_key
    return [] if key is None else list(config_value(config, key))


def experiment_n_states(config: dict, experiment: str) -> int | None:
    """Initial states per cell that the config asks for (None: all of the source's)."""
    key = EXPERIMENTS[experiment].n_states_key
    return None if key is None else int(config_value(config, key))


@dataclass(frozen=True)
class VideoSelection:
    """Which of an experiment's cells the videos film: the first ``policies``, ``seeds`` and ``tasks``
    of its cells (config order; None: every one). In each cell :mod:`geocond.evaluate.videos` films
    the first episode of every variant."""

    policies: int | None = None
    seeds: int | None = None
    tasks: int | None = None


VIDEO_SELECTIONS: dict[str, VideoSelection] = {
    # the first study seed's policy (seed 0 in every shipped profile), every condition and task
    "main": VideoSelection(seeds=1),
    # the first layout condition on the first layout task (one seed): one episode per shift
    "layout": VideoSelection(policies=1, tasks=1),
    # every state policy: one episode per angle
    "frame": VideoSelection(),
}


def video_cells(config: dict, experiment: str) -> list[Cell]:
    """The cells the videos of ``experiment`` film (:data:`VIDEO_SELECTIONS`), in config order."""
    exp, chosen = EXPERIMENTS[experiment], VIDEO_SELECTIONS[experiment]
    return _grid(_as_list(config_value(config, exp.policies_key))[:chosen.policies],
                 _as_list(config_value(config, exp.seeds_key))[:chosen.seeds],
                 experiment_tasks(config, experiment)[:chosen.tasks])


def filmed_cells(config: dict) -> set[tuple[str, str, int]]:
    """(experiment, policy, seed) of every cell the configured videos film."""
    return {(e, name, seed) for e in config["videos"]["experiments"] for name, seed, _ in video_cells(config, e)}


# ---- the settings a training run gets -----------------------------------------------------------
def _without_threads(train: dict) -> dict:
    """A train section as settings: its threads are the job's (--threads), not a result setting."""
    return {k: v for k, v in train.items() if k != "threads"}


def condition_settings(config: dict, condition: str) -> dict:
    """The backbone/policy/train settings of one condition's runs: the shared sections with that
    condition's ``condition_overrides`` (threads left out of train)."""
    overrides = config["condition_overrides"].get(condition, {})
    return {
        "backbone": config["backbone"],
        "policy": {**config["policy"], **overrides.get("policy", {})},
        "train": _without_threads({**config["train"], **overrides.get("train", {})}),
    }


def state_policy_settings(config: dict) -> dict:
    """The backbone/policy/train settings of the frame diagnostic's state policies (``frame.policy``,
    ``frame.train``)."""
    return {"backbone": config["backbone"], "policy": dict(config["frame"].get("policy", {})),
            "train": _without_threads(config["frame"]["train"])}


# ---- checks -----------------------------------------------------------------------------------
def _names(values: Sequence) -> str:
    return ", ".join(str(v) for v in values)


def _not_in(key: str, values: Iterable, allowed: Sequence, expected: str, why: str = "") -> list[str]:
    bad = [v for v in values if v not in allowed]
    if not bad:
        return []
    return [f"config {key}: {bad} {'is' if len(bad) == 1 else 'are'} not {expected} ({_names(allowed)}){why}"]


def _one_not_in(key: str, value, allowed: Sequence, expected: str, why: str = "") -> list[str]:
    return [] if value in allowed else [f"config {key}: {value!r} is not {expected} ({_names(allowed)}){why}"]


def _vocabulary(config: dict) -> list[str]:
    """Names the schema leaves open (it does not list the registries) must be registry entries."""
    known, conditions = list(CONDITIONS), "in geocond.conditions.CONDITIONS"
    return [
        *_not_in("study.conditions", config["study"]["conditions"], known, conditions),
        *_not_in("layout.conditions", config["layout"]["conditions"], known, conditions),
        *_not_in("knockout.conditions", config["knockout"]["conditions"], known, conditions),
        *_not_in("condition_overrides", list(config["condition_overrides"]), known, conditions),
        *_not_in("frame.policies", config["frame"]["policies"], STATE_POLICIES, "in geocond.policies.STATE_POLICIES"),
        *_not_in("knockout.modes", config["knockout"]["modes"], KNOCKOUT_MODES,
                 "in geocond.experiments.KNOCKOUT_MODES"),
        *_not_in("videos.experiments", config["videos"]["experiments"], list(VIDEO_SELECTIONS),
                 "in geocond.workflow_config.VIDEO_SELECTIONS"),
    ]


def _diagnostics_use_the_study(config: dict) -> list[str]:
    """The diagnostics evaluate the study's own policies on the study's tasks: the manifest splits
    only ``study.tasks``, and the knockout pairs each episode with the same policy's main episode."""
    study = config["study"]
    known = set(CONDITIONS)
    knockout = [c for c in config["knockout"]["conditions"] if c in known]
    without_gate = [c for c in knockout if not CONDITIONS[c].uses_gate]
    why = "; the manifest splits only the demos of study.tasks (LIBERO-Spatial tasks are 0..9)"
    problems = [
        *_one_not_in("frame.task", config["frame"]["task"], study["tasks"], "in study.tasks", why),
        *_not_in("layout.tasks", config["layout"]["tasks"], study["tasks"], "in study.tasks", why),
        *_not_in("layout.conditions", [c for c in config["layout"]["conditions"] if c in known],
                 study["conditions"], "in study.conditions"),
        *_one_not_in("layout.seed", config["layout"]["seed"], study["seeds"], "one of study.seeds"),
        *_not_in("knockout.conditions", knockout, study["conditions"], "in study.conditions"),
        *_not_in("knockout.seeds", config["knockout"]["seeds"], study["seeds"], "in study.seeds"),
    ]
    if without_gate:
        gated = [c for c in CONDITIONS if CONDITIONS[c].uses_gate]
        problems.append(f"config knockout.conditions: {without_gate} have no gate adapter to knock out; "
                        f"expected gate conditions ({_names(gated)})")
    return problems


def _analysis(config: dict) -> list[str]:
    """Baseline and contrasts name conditions the analysed records have: the study's, or, for
    supplied records (``analysis.records_dir``), any condition of the registry."""
    analysis = config["analysis"]
    if analysis["records_dir"] is None:
        allowed, expected = config["study"]["conditions"], "in study.conditions"
    else:
        allowed, expected = list(CONDITIONS), "in geocond.conditions.CONDITIONS"
    problems = _one_not_in("analysis.baseline", analysis["baseline"], allowed, expected)
    for i, (a, b) in enumerate(analysis["contrasts"]):
        problems += _not_in(f"analysis.contrasts[{i}]", [a, b], allowed, expected)
        if a == b:
            problems.append(f"config analysis.contrasts[{i}]: [{a}, {b}] compares a condition with itself; "
                            "expected two different conditions")
    return problems


def _data_sizes(config: dict) -> list[str]:
    """What the demonstrations and the benchmark's initial states can give (geocond.data.manifest).

    Scripted demos start from distinct benchmark states (one demo each, geocond demos), and held-out
    states exclude the training demos' states; official files say nothing about their demos' states,
    so their held-out states are drawn from all of them."""
    data, states = config["data"], LIBERO_SPATIAL_N_INIT_STATES
    n_train, n_heldout = data["n_train"], data["n_heldout"]
    problems = []
    if data["source"] == "scripted":
        if data["demos_per_task"] > states:
            problems.append(f"config data.demos_per_task: {data['demos_per_task']}, but a LIBERO-Spatial task has "
                            f"{states} initial states and a scripted demo starts from its own; expected <= {states}")
        if n_train > data["demos_per_task"]:
            problems.append(f"config data.n_train: {n_train} training demos per task, but data.demos_per_task makes "
                            f"{data['demos_per_task']}; expected n_train <= demos_per_task")
        if n_train + n_heldout > states:
            problems.append(f"config data.n_train + data.n_heldout: {n_train} + {n_heldout} initial states per task, "
                            f"but a LIBERO-Spatial task has {states} and held-out states exclude the training demos'; "
                            f"expected n_train + n_heldout <= {states}")
    elif n_heldout > states:
        problems.append(f"config data.n_heldout: {n_heldout} held-out initial states per task, but a LIBERO-Spatial "
                        f"task has {states}; expected <= {states}")
    return problems


def _experiment_states(config: dict) -> list[str]:
    """An experiment's states per cell must exist in its source (geocond.data.manifest.initial_states)."""
    if _data_sizes(config):
        return []  # the data's own sizes are wrong: that problem, not its consequences
    data, problems = config["data"], []
    for exp in EXPERIMENTS.values():
        n = experiment_n_states(config, exp.name)
        if n is None:
            continue
        if exp.init_states == "heldout":
            available = data["n_heldout"]
            where = f"data.n_heldout = {available} held-out states"
        else:  # the first states of its training demonstrations, for scripted and official files alike
            available = data["n_train"]
            where = f"data.n_train = {available} training demonstrations"
        if n > available:
            problems.append(f"config {exp.n_states_key}: {n} initial states per cell for experiment {exp.name!r}, "
                            f"but a task has {where}; expected <= {available}")
    return problems


_FIELD_PROBLEM = re.compile(r"^[^:]*: field '(?P<field>\w+)'(?P<why>.*)$", re.S)


def _section_problem(key: str, cls: type, err: InputError) -> str:
    """A configuration dataclass's InputError about the config section at ``key``, naming the key.

    ``<what> config: field 'F' (V) ...`` becomes ``config KEY.F: V ...``, and each other field it
    names, ``'G'``, becomes ``KEY.G``; any other message is prefixed with ``config KEY``."""
    message = str(err)
    found = _FIELD_PROBLEM.match(message)
    if found is None:
        return message if message.startswith(f"config {key}") else f"config {key}: {message}"
    why = found["why"].removeprefix(":").strip()
    why = re.sub(r"^\(([^()]*)\) ", r"\1 ", why)  # the field's value, given in parentheses
    names = {f.name for f in fields(cls)}
    why = re.sub(r"'(\w+)'", lambda m: f"{key}.{m[1]}" if m[1] in names else m[0], why)
    return f"config {key}.{found['field']}: {why}"


def _overridden(config: dict, section: str) -> dict[str, dict]:
    """Each condition whose ``condition_overrides`` change ``section``: its settings (condition_settings)."""
    return {c: condition_settings(config, c) for c, override in config["condition_overrides"].items()
            if section in override}


def _train_sections(config: dict) -> list[str]:
    """Every train section a run gets builds the trainer's TrainConfig (its rules, e.g. checkpoints
    on log steps): the shared one, the frame diagnostic's and each per-condition override's."""
    sections = {"train": _without_threads(config["train"]), "frame.train": state_policy_settings(config)["train"]}
    for condition, settings in _overridden(config, "train").items():
        sections[f"condition_overrides.{condition}.train"] = settings["train"]
    problems = []
    for key, train in sections.items():
        try:
            dataclass_from_dict(TrainConfig, train, f"config {key}")
        except InputError as err:
            problems.append(_section_problem(key, TrainConfig, err))
    return problems


def _policy_sections(config: dict) -> list[str]:
    """Every condition's policy section builds its policy configuration as a training job does
    (geocond.model.saved_policy.policy_config: condition and seed filled in, e.g. open_loop_steps
    <= chunk), and so does every state policy's ``frame.policy``; a problem of the shared section is
    reported once, under ``policy``."""
    overridden = _overridden(config, "policy")
    conditions = [c for c in dict.fromkeys([*config["study"]["conditions"], *overridden]) if c in CONDITIONS]
    sections = [(f"condition_overrides.{c}.policy" if c in overridden else "policy", c,
                 condition_settings(config, c)["policy"]) for c in conditions]
    sections += [("frame.policy", name, state_policy_settings(config)["policy"])
                 for name in config["frame"]["policies"] if name in STATE_POLICIES]
    problems = []
    for key, name, values in sections:
        spec = get_policy(name)
        try:
            policy_config(spec, 0, values, {})
        except InputError as err:
            problem = _section_problem(key, POLICY_TYPES[spec.type].config_class, err)
            if problem not in problems:
                problems.append(problem)
    return problems


def _variants(config: dict) -> list[str]:
    """Each experiment's variants name its records: finite numbers, each once (as geocond evaluate
    checks its --variants)."""
    problems = []
    for exp in EXPERIMENTS.values():
        if exp.variants_key is not None and (why := exp.variant_problem(experiment_variants(config, exp.name))):
            problems.append(f"config {exp.variants_key}: {why}")
    return problems


# ---- a supplied records folder ------------------------------------------------------------------
# Snakemake reads {...} in a path as a wildcard (WildcardError) and <name> as a path variable (an
# undefined one: UndefinedPathvarException; <results> silently becomes results), and it writes every
# input path to its lock file as UTF-8 (a name that is not valid UTF-8: UnicodeEncodeError).
SNAKEMAKE_SPECIAL_CHARACTERS = "{}<>"
RECORDS_DIR_NAMES = (f"file and folder names of any character but {' '.join(SNAKEMAKE_SPECIAL_CHARACTERS)} "
                     "(Snakemake reads {...} in a path as a wildcard and <...> as a path variable), in valid UTF-8")


def supplied_record_files(folder) -> list[str]:
    """The ``.jsonl`` files the analysis reads from a supplied records folder (every one below it,
    sorted): the analyze rule's input, and what :func:`records_dir_problems` checks."""
    return sorted(str(p) for p in Path(folder).rglob("*.jsonl"))


def _is_utf8(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def _name_problem(path: str) -> str | None:
    special = sorted({c for c in path if c in SNAKEMAKE_SPECIAL_CHARACTERS}, key=SNAKEMAKE_SPECIAL_CHARACTERS.index)
    if special:
        return f"holds {' '.join(special)}"
    if not _is_utf8(path):
        return "is not valid UTF-8"
    return None


def records_dir_problems(config: dict, output_roots: Sequence[str] = ()) -> list[str]:
    """A supplied records folder must lie outside every folder the workflow's rules write to
    (``output_roots``, relative to the working directory: Snakemake deletes and remakes a rule's
    outputs, and a folder holding them would feed the analysis the workflow's own records), and the
    paths of its files must be ones Snakemake takes as written (:data:`RECORDS_DIR_NAMES`)."""
    folder = config["analysis"]["records_dir"]
    if folder is None:
        return []
    key, where = "config analysis.records_dir", Path(folder).resolve()
    for root in output_roots:
        resolved = Path(root).resolve()
        if where == resolved or resolved in where.parents:
            relation = f"lies in {resolved}"
        elif where in resolved.parents:
            relation = f"holds {resolved}"
        else:
            continue
        return [f"{key}: {folder!r} ({where}) {relation}, the folder every rule of the workflow writes its "
                f"outputs to (Snakemake deletes and remakes a rule's outputs, and the analysis would read the "
                f"workflow's own records); expected a folder outside {resolved}"]
    named = [("folder", str(folder))] + [("file", f) for f in supplied_record_files(folder)]
    for kind, path in named:
        if (why := _name_problem(path)) is not None:
            return [f"{key}: {kind} {path!r} {why}; expected {RECORDS_DIR_NAMES}"]  # the first, as Snakemake stops
    return []


CHECKS = (_vocabulary, _diagnostics_use_the_study, _analysis, _data_sizes, _experiment_states, _train_sections,
          _policy_sections, _variants)


def config_problems(config: dict, output_roots: Sequence[str] = ()) -> list[str]:
    """Every problem of a schema-valid workflow config, one message each (empty: none);
    ``output_roots``: the folders the workflow's rules write to (:func:`records_dir_problems`)."""
    return [problem for check in CHECKS for problem in check(config)] + records_dir_problems(config, output_roots)


def check_config(config: dict, output_roots: Sequence[str] = ()) -> None:
    """Raise InputError listing every problem of a schema-valid workflow config."""
    problems = config_problems(config, output_roots)
    if problems:
        lines = "\n".join(f"  - {p}" for p in problems)
        raise InputError(f"the workflow config has {len(problems)} problem(s), nothing was run:\n{lines}")


def check_device(device: str) -> None:
    """``device`` must exist on this machine (torch is imported only for a CUDA device)."""
    if not device.startswith("cuda"):
        return

    try:
        resolve_device(device)
    except InputError as err:
        raise InputError(f"config {err}; expected auto or cpu on this machine, or run the jobs where "
                         "that device exists") from None
