"""What the workflow checks in its config before any job runs, and how it reads ``--config``.

The schema (workflow/schemas/config.schema.yaml) checks keys and types. :func:`check_config` checks
what a schema cannot say: names that must be registry entries, keys that must agree with each other
(a diagnostic's tasks, conditions and seeds are the study's), sizes the data can give, and the
trainer's interval rule. It reports every problem at once, each naming its config key and what was
expected. :func:`check_device` checks ``device`` against the machine the jobs run on (it imports
torch, so only for a CUDA device).

:func:`command_line_config` reads ``snakemake --config KEY=VALUE`` the way a config file is read:
Snakemake types a top-level value itself but hands nested values over as strings, so
``--config train='{steps: 5}'`` would be ``{"steps": "5"}`` and ``records_dir: null`` the string
``"null"``. No torch, no simulator: the Snakefile imports this module on every start.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from geocond.conditions import CONDITIONS
from geocond.data.hdf5 import LIBERO_SPATIAL_N_INIT_STATES
from geocond.errors import InputError
from geocond.evaluate.videos import VIDEO_CELLS
from geocond.experiments import EXPERIMENTS, KNOCKOUT_MODES
from geocond.policies import STATE_POLICIES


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
        *_not_in("videos.experiments", config["videos"]["experiments"], list(VIDEO_CELLS),
                 "in geocond.evaluate.videos.VIDEO_CELLS"),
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
        n = exp.n_states(config)
        if n is None:
            continue
        if exp.init_states == "heldout":
            available = data["n_heldout"]
            where = f"data.n_heldout = {available} held-out states"
        elif data["source"] == "scripted":
            available = data["n_train"]
            where = f"data.n_train = {available} training states"
        else:
            available = LIBERO_SPATIAL_N_INIT_STATES - data["n_heldout"]
            where = f"{LIBERO_SPATIAL_N_INIT_STATES} - data.n_heldout = {available} states that are not held out"
        if n > available:
            problems.append(f"config {exp.n_states_key}: {n} initial states per cell for experiment {exp.name!r}, "
                            f"but a task has {where}; expected <= {available}")
    return problems


def _train_intervals(config: dict) -> list[str]:
    """Checkpoints sit on log boundaries (geocond.train.trainer): checkpoint_every must be a
    multiple of log_every in every train section a run gets, per-condition overrides included."""
    sections = {"train": config["train"], "frame.train": config["frame"]["train"]}
    for condition, override in config["condition_overrides"].items():
        if "train" in override:
            sections[f"condition_overrides.{condition}.train"] = {**config["train"], **override["train"]}
    problems = []
    for key, train in sections.items():
        log_every, checkpoint_every = train["log_every"], train["checkpoint_every"]
        if checkpoint_every % log_every:
            problems.append(f"config {key}.checkpoint_every: {checkpoint_every} is not a multiple of "
                            f"{key}.log_every ({log_every}); expected a multiple (checkpoints sit on log steps)")
    return problems


def _chunk_execution(config: dict) -> list[str]:
    """A policy executes at most the chunk it predicts: open_loop_steps <= chunk in the policy
    section every condition gets, per-condition overrides included (as PolicyConfig checks it)."""
    from geocond.actions import CHUNK, open_loop_problem

    sections = {"policy": config["policy"]}
    for condition, override in config["condition_overrides"].items():
        if "policy" in override:
            sections[f"condition_overrides.{condition}.policy"] = {**config["policy"], **override["policy"]}
    problems = []
    for key, policy in sections.items():
        why = open_loop_problem(policy.get("chunk", CHUNK), policy.get("open_loop_steps", 1))
        if why is not None:
            problems.append(f"config {key}.open_loop_steps: {why}")
    return problems


CHECKS = (_vocabulary, _diagnostics_use_the_study, _analysis, _data_sizes, _experiment_states, _train_intervals,
          _chunk_execution)


def config_problems(config: dict) -> list[str]:
    """Every problem of a schema-valid workflow config, one message each (empty: none)."""
    return [problem for check in CHECKS for problem in check(config)]


def check_config(config: dict) -> None:
    """Raise InputError listing every problem of a schema-valid workflow config."""
    problems = config_problems(config)
    if problems:
        lines = "\n".join(f"  - {p}" for p in problems)
        raise InputError(f"the workflow config has {len(problems)} problem(s), nothing was run:\n{lines}")


def check_device(device: str) -> None:
    """``device`` must exist on this machine (torch is imported only for a CUDA device)."""
    if not device.startswith("cuda"):
        return
    from geocond.settings import resolve_device

    try:
        resolve_device(device)
    except InputError as err:
        raise InputError(f"config {err}; expected auto or cpu on this machine, or run the jobs where "
                         "that device exists") from None
