# Helpers shared by the rules: paths, wildcard constraints and config lookups. No study logic:
# every rule calls one geocond command, the study's vocabulary (conditions, state policies,
# experiments, knockout modes) comes from the library's registries, and what the config asks for
# (cells, variants, settings, videos) from geocond.workflow_config, the one reader of its shape.
import hashlib
import json
import re
import shlex
from pathlib import Path

from snakemake.exceptions import WorkflowError

try:
    from geocond.analysis.trajectory_figures import TRAJECTORY_FIGURES
    from geocond.conditions import CONDITIONS
    from geocond.errors import InputError
    from geocond.evaluate.trajectory_files import trajectory_path
    from geocond.experiments import EXPERIMENTS, job_experiments
    from geocond.policies import POLICIES, STATE_POLICIES
    from geocond.workflow_config import (
        VIDEO_SELECTIONS,
        check_config,
        check_device,
        command_line_config,
        condition_settings,
        config_tasks,
        experiment_cells,
        experiment_n_states,
        experiment_variants,
        filmed_cells,
        snakemake_internal,
        state_policy_settings,
        supplied_record_files,
        video_cells,
    )
except ImportError as err:
    raise ImportError(
        f"the workflow reads its conditions, policies and experiments from the geocond library ({err}); "
        "run snakemake from the environment scripts/install.sh makes (. .venv/bin/activate)"
    ) from None

RESULTS = "results"


def _alternatives(names):
    return "|".join(n.replace("-", r"\-") for n in names)


# {condition}: a condition (the train rule); {state_policy}: a state-only policy of the frame
# diagnostic (the train_state_policy rule); {policy}: any registered policy (the evaluation rules).
wildcard_constraints:
    condition=_alternatives(CONDITIONS),
    state_policy=_alternatives(STATE_POLICIES),
    policy=_alternatives(POLICIES),
    experiment=_alternatives(EXPERIMENTS),
    seed=r"\d+",
    task=r"\d+",


def workflow_internal(name):
    """workflow.<name>, one of the Snakemake internals geocond.workflow_config.SNAKEMAKE_INTERNALS
    lists (not public API): a WorkflowError naming the Snakemake version where one is missing."""
    return snakemake_internal(workflow, name)


def stop_on_config_problems():
    """geocond.workflow_config's checks of the validated config, as one message naming each key
    (a supplied records folder outside every rule's outputs, which all lie under RESULTS)."""
    try:
        check_config(config, output_roots=[RESULTS])
    except InputError as err:
        raise WorkflowError(str(err)) from None


def stop_on_missing_device():
    """A CUDA device must exist on this machine when the jobs run here; on a cluster the jobs'
    machines decide (the login node may have no GPU)."""
    if not workflow_internal("local_exec"):
        return
    try:
        check_device(config["device"])
    except InputError as err:
        raise WorkflowError(str(err)) from None


def analysis_only():
    """True when the config points the analysis at supplied records: nothing else runs."""
    return config["analysis"]["records_dir"] is not None


def shell_json(value):
    """A config value as one shell-safe JSON word (params: track it; the command parses it)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"))
    if "'" in text:
        raise ValueError(f"config value {text}: single quotes are not supported in settings")
    return f"'{text}'"


# ---- data -------------------------------------------------------------------------------------
def official_demo_files():
    folder = config["data"]["official_dir"]
    if folder is None:
        raise ValueError(
            "config data.official_dir: null, but data.source is 'official' (expected a folder of LIBERO-Spatial *.hdf5 files)"
        )
    files = sorted(str(p) for p in Path(folder).glob("*.hdf5"))
    if not files:
        raise ValueError(f"config data.official_dir: no .hdf5 files in {folder!r}")
    return files


def demo_files():
    if config["data"]["source"] == "official":
        return official_demo_files()
    return expand(f"{RESULTS}/data/demos/task{{task}}.hdf5", task=config["study"]["tasks"])


def official_lock_args():
    """Official files are checked against (or, the first time, pinned in) the lock file."""
    if config["data"]["source"] != "official":
        return ""
    return shell_words("--lock", config["data"]["official_lock"])


def check_demos_at_start():
    """Before any job: a changed, missing or extra demo file stops the run (the manifest rule would
    otherwise re-make the manifest from the altered files). Only the main process checks."""
    from snakemake.logging import logger
    from snakemake_interface_executor_plugins.settings import ExecMode

    from geocond.data.manifest import check_demos_before_work

    if analysis_only() or workflow_internal("exec_mode") != ExecMode.DEFAULT:
        return
    official = config["data"]["source"] == "official"
    try:
        checked = check_demos_before_work(
            MANIFEST, official_demo_files() if official else None, config["data"]["official_lock"] if official else None
        )
    except InputError as err:
        raise WorkflowError(f"demonstrations: {err}") from None
    for line in checked:
        logger.info(f"geocond: {line}")


def report_policies_that_did_not_fit():
    """After a run: name every policy that failed all of its own training states of a task (the
    closed-loop fit check, summary.json "fit"), so a low held-out rate is not read as generalisation."""
    from snakemake.logging import logger

    from geocond.analysis.summary import fit_warnings

    summary = Path(f"{RESULTS}/analysis/summary.json")
    if analysis_only() or not summary.is_file():
        return
    for line in fit_warnings(json.loads(summary.read_text())):
        logger.warning(f"geocond: {line}")


MANIFEST = f"{RESULTS}/data/manifest.json"
VERIFIED = f"{RESULTS}/data/manifest.verified"


def cache_file(task):
    return f"{RESULTS}/data/cache/task{task}.h5"


def vision_file(task):
    return f"{RESULTS}/data/vision/task{task}.h5"


# ---- scheduling -------------------------------------------------------------------------------
# The videos wait for a few cells (geocond.workflow_config.video_cells) and are long jobs: their
# policies' training and their cells go first (priority 1) and the videos as soon as they can (2),
# so that they run beside the other evaluations instead of alone at the end of a run.
def filmed_training_first(wildcards):
    """train: {condition}; train_state_policy: {state_policy}."""
    policy = getattr(wildcards, "condition", None) or wildcards.state_policy
    return int(any((p, s) == (policy, int(wildcards.seed)) for _, p, s in filmed_cells(config)))


def filmed_cells_first(wildcards):
    """An evaluation job's priority: 1 when the videos film its cell (the shared job's: its first
    experiment's cell), else 0."""
    experiment = job_experiments_of(wildcards)[0]
    cell = (wildcards.policy, int(wildcards.seed), int(wildcards.task))
    return int(experiment in config["videos"]["experiments"] and cell in video_cells(config, experiment))


def train_dir(policy, seed):
    return f"{RESULTS}/train/{policy}/seed{seed}"


# ---- evaluation -------------------------------------------------------------------------------
def eval_settings():
    return {"backbone": config["backbone"], "sim": config["sim"]}


def job_experiments_of(wildcards):
    """The experiments an evaluation job runs: {experiment}'s, or those of a shared job's rule."""
    if hasattr(wildcards, "experiment"):
        return job_experiments(wildcards.experiment)
    return SHARED_JOB_EXPERIMENTS


def job_experiment_names(wildcards):
    return " ".join(job_experiments_of(wildcards))


def experiment_args(wildcards):
    """The job's variants and initial states per cell, at its experiments' registry entries' keys
    (--episodes: one value per experiment, ``all`` for every state of its source)."""
    experiments = job_experiments_of(wildcards)
    variants = [str(v) for e in experiments for v in experiment_variants(config, e)]
    counts = [experiment_n_states(config, e) for e in experiments]
    args = [f"--variants {' '.join(variants)}"] if variants else []
    if any(n is not None for n in counts):
        args.append("--episodes " + " ".join("all" if n is None else str(n) for n in counts))
    return " ".join(args)


def experiments_on_tasks(tasks_key):
    """The experiments with an evaluation job of their own (not one they share with another: the
    main matrix's rolls out the fit check too) whose tasks are the config list at ``tasks_key``."""
    return [e.name for e in EXPERIMENTS.values() if e.tasks_key == tasks_key and job_experiments(e.name) == [e.name]]


def tasks_at(tasks_key):
    """A {task} constraint: the tasks of the config list at ``tasks_key`` (none: a pattern that
    matches nothing), so a job is planned only for a configured cell."""
    return _alternatives(str(t) for t in config_tasks(config, tasks_key)) or r"(?!)"


# The one shared evaluation job: the main matrix's, which also rolls out the fit check
# (geocond.experiments: fit's rolls_out_with).
SHARED_JOB_EXPERIMENTS = job_experiments("main")

# The group of an evaluation job, one per (experiment, policy, seed): Snakemake forms groups only
# on a cluster (and in dry-runs), where --group-components with these names (wildcards left in)
# submits several of a policy's cells as one job (profiles/slurm/config.yaml).
EVAL_GROUP = "eval-{experiment}-{policy}-seed{seed}"
SHARED_EVAL_GROUP = f"eval-{'+'.join(SHARED_JOB_EXPERIMENTS)}-{{policy}}-seed{{seed}}"


def cell_records(experiments):
    """One evaluation job's records files: its (policy, seed, task) cell of each experiment, with
    the wildcards left in ({experiment} for a job of one experiment)."""
    return [eval_record_file(e, "{policy}", "{seed}", "{task}") for e in experiments]


def eval_record_file(experiment, policy, seed, task):
    return f"{RESULTS}/eval/{experiment}/{policy}/seed{seed}/task{task}.jsonl"


def eval_records(experiment):
    return [eval_record_file(experiment, p, s, t) for p, s, t in experiment_cells(config, experiment)]


def trajectory_files(record_files):
    """The trajectories stored beside each cell's records (geocond.evaluate.trajectory_files)."""
    return [str(trajectory_path(f)) for f in record_files]


# ---- videos and trajectory figures ------------------------------------------------------------
def video_records(experiment):
    """The cells the videos of ``experiment`` film (geocond.workflow_config.video_cells)."""
    return [eval_record_file(experiment, p, s, t) for p, s, t in video_cells(config, experiment)]


def video_targets():
    if analysis_only():
        return []
    return [f"{RESULTS}/videos/{e}" for e in config["videos"]["experiments"] if video_records(e)]


def trajectory_targets():
    if analysis_only():
        return []
    return [f"{RESULTS}/trajectories/{e}" for e in TRAJECTORY_FIGURES if eval_records(e)]


# ---- targets ----------------------------------------------------------------------------------
def training_curves():
    s = config["study"]
    return expand(f"{RESULTS}/train/{{condition}}/seed{{seed}}/curve.tsv", condition=s["conditions"], seed=s["seeds"])


def analysis_record_files():
    """The .jsonl files the analysis reads: a supplied folder, or what the workflow produces."""
    folder = config["analysis"]["records_dir"]
    if folder is not None:
        files = supplied_record_files(folder)
        if not files:
            raise ValueError(
                f"config analysis.records_dir: no .jsonl files under {folder!r} (expected a folder of episode records)"
            )
        return files
    return [f for experiment in EXPERIMENTS for f in eval_records(experiment)]


def training_summaries():
    """The training summaries of the study's runs (the fit table, and which runs failed); none
    when the analysis reads supplied records."""
    if analysis_only():
        return []
    s = config["study"]
    return expand(
        f"{RESULTS}/train/{{condition}}/seed{{seed}}/summary.json", condition=s["conditions"], seed=s["seeds"]
    )


def contrast_args():
    """The configured contrasts; an empty list is --no-contrasts (the command's default is the study's)."""
    contrasts = config["analysis"]["contrasts"]
    if not contrasts:
        return "--no-contrasts"
    return " ".join(f"--contrast {a} {b}" for a, b in contrasts)


def failed_run_args():
    return " ".join(shell_words("--failed-run", run) for run in config["analysis"]["failed_runs"])


def shell_words(*words):
    """Words for a rule's shell command, each quoted (paths may hold spaces)."""
    return " ".join(shlex.quote(str(w)) for w in words)


LAST_GOOD_ANALYSIS = f"{RESULTS}/analysis-last-good"
SUPPLIED_LAST_GOOD_ANALYSES = f"{RESULTS}/analysis-last-good-supplied"


def supplied_records_name(folder):
    """A supplied records folder as one plain path component: its name (characters outside
    letters, digits and ._+- replaced by _) and 8 hex digits of the SHA-256 of its absolute path,
    so two folders of the same name keep apart."""
    path = Path(folder).resolve()
    name = re.sub(r"[^A-Za-z0-9._+-]+", "_", path.name).lstrip("._+-") or "records"
    return f"{name}-{hashlib.sha256(str(path).encode()).hexdigest()[:8]}"


def last_good_analysis():
    """Where `all` keeps the last accepted analysis: the workflow's own records in
    results/analysis-last-good; supplied records (analysis.records_dir) in a folder of their own per
    records folder, so an analysis of another dataset never replaces the workflow's (or another's)."""
    folder = config["analysis"]["records_dir"]
    if folder is None:
        return LAST_GOOD_ANALYSIS
    return f"{SUPPLIED_LAST_GOOD_ANALYSES}/{supplied_records_name(folder)}"


def all_targets():
    targets = [last_good_analysis()]
    if not analysis_only():
        targets += training_curves() + video_targets() + trajectory_targets()
    return targets
