"""The Snakemake workflow: config validation, dry-runs of every shipped config, lint."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import copy_workflow
from fixtures.workflow_runs import job_counts, snakemake, write_config

ROOT = Path(__file__).resolve().parents[2]
SNAKEMAKE = [sys.executable, "-m", "snakemake"]








def planned_cells(output: str) -> dict[str, int]:
    """Evaluation cells planned per experiment (every records file among the jobs' outputs)."""
    cells: dict[str, int] = {}
    for line in output.splitlines():
        if line.strip().startswith("output: results/eval/"):
            for path in line.strip().removeprefix("output: ").split(", "):
                if path.endswith(".jsonl"):
                    experiment = path.split("/")[2]
                    cells[experiment] = cells.get(experiment, 0) + 1
    return cells


def evaluation_jobs(counts: dict[str, int]) -> int:
    return sum(n for rule, n in counts.items() if rule.startswith("evaluate"))


def test_default_config_dry_run_plans_the_whole_study(workdir):
    proc = snakemake("-n", "all", cwd=workdir)
    counts = job_counts(proc.stdout)
    assert counts["train"] == 6 * 3 and counts["train_state_policy"] == 3
    assert planned_cells(proc.stdout) == {"main": 6 * 3 * 3, "fit": 6 * 3 * 3, "layout": 4 * 2, "knockout": 2 * 3,
                                          "frame": 3}
    # one job per (experiment, policy, seed, task) cell; main's also rolls out its task's fit cell
    assert evaluation_jobs(counts) == 54 + 8 + 6 + 3
    assert counts["evaluate_main"] == 54 and counts["evaluate"] == 6
    assert counts["evaluate_layout"] == 8 and counts["evaluate_frame"] == 3
    assert counts["verify_manifest"] == 1 and counts["analyze"] == 1
    assert counts["videos"] == 3 and counts["trajectory_figures"] == 2  # main, layout, frame; main, frame


def test_videos_film_the_configured_selection_of_cells(workdir):
    """main: the first seed's cell of every (condition, task); layout: the first condition's first
    task; frame: every state policy. One job per experiment, reading those cells' trajectories."""
    proc = snakemake("-n", "-p", "all", cwd=workdir)
    config = yaml.safe_load((workdir / "config/config.yaml").read_text())
    s, layout, frame = config["study"], config["layout"], config["frame"]
    expected = {
        "main": [f"results/eval/main/{c}/seed{s['seeds'][0]}/task{t}.jsonl" for c in s["conditions"] for t in s["tasks"]],
        "layout": [f"results/eval/layout/{layout['conditions'][0]}/seed{layout['seed']}/task{layout['tasks'][0]}.jsonl"],
        "frame": [f"results/eval/frame/{p}/seed{frame['seed']}/task{frame['task']}.jsonl" for p in frame["policies"]],
    }
    commands = [line.split("geocond videos ", 1)[1] for line in proc.stdout.splitlines() if "geocond videos " in line]
    assert len(commands) == 3
    for experiment, cells in expected.items():
        [cmd] = [c for c in commands if f"--out results/videos/{experiment} " in c]
        assert cmd.split(" --size")[0].split() == cells
        assert "--size 256 --frame-every 4" in cmd
    none = write_config(workdir, videos={"experiments": []})
    counts = job_counts(snakemake("-n", "all", "--configfile", none, cwd=workdir).stdout)
    assert "videos" not in counts and counts["trajectory_figures"] == 2


def test_smoke_config_dry_run_runs_every_rule_and_experiment(workdir):
    proc = snakemake("-n", "all", "--configfile", "config/smoke.yaml", cwd=workdir)
    rules = {"demos", "manifest", "verify_manifest", "cache", "vision_features", "train", "train_state_policy",
             "evaluate", "analyze"}
    assert rules <= set(job_counts(proc.stdout))
    assert set(planned_cells(proc.stdout)) == {"main", "fit", "frame", "layout", "knockout"}


def evaluate_commands(output: str) -> list[str]:
    return [line.split("geocond evaluate ", 1)[1] for line in output.splitlines() if "geocond evaluate " in line]


@pytest.mark.parametrize("configfiles, cell", [
    ((), "results/eval/main/c2/seed1/task4.jsonl"),
    (("config/smoke.yaml",), "results/eval/main/c2/seed0/task8.jsonl"),
])
def test_one_main_cell_plans_exactly_its_job_with_its_fit_cell_and_the_upstream_it_lacks(workdir, configfiles, cell):
    args = [a for f in configfiles for a in ("--configfile", f)]
    proc = snakemake("-n", "-p", cell, *args, cwd=workdir)
    counts = job_counts(proc.stdout)
    assert evaluation_jobs(counts) == counts["evaluate_main"] == 1
    assert planned_cells(proc.stdout) == {"main": 1, "fit": 1}
    # upstream: the data pipeline and the one training run this cell's policy needs
    assert set(counts) == {"evaluate_main", "train", "demos", "manifest", "verify_manifest", "cache", "vision_features"}
    assert counts["train"] == 1 and "output: results/train/c2/seed" in proc.stdout
    (command,) = evaluate_commands(proc.stdout)
    task = cell.split("task")[-1].split(".")[0]
    assert command.startswith("--experiment main fit ") and f" --task {task} " in command
    assert "--episodes all 1 " in command  # every held-out state; fit.n_states own training states
    assert command.split("--out ")[1].split(" >")[0].split() == [cell, cell.replace("/main/", "/fit/")]
    fit_cell = snakemake("-n", "-p", cell.replace("/main/", "/fit/"), *args, cwd=workdir).stdout
    assert job_counts(fit_cell)["evaluate_main"] == 1 and evaluate_commands(fit_cell) == [command]


def test_one_cell_of_every_experiment_plans_exactly_its_job(workdir):
    """The last cell of each experiment in the smoke config, as a target: one evaluation job, on
    its one task; a task outside the experiment's tasks has no rule."""
    from snakemake.utils import update_config

    from geocond.workflow_config import experiment_cells

    config = yaml.safe_load((workdir / "config/config.yaml").read_text())
    update_config(config, yaml.safe_load((workdir / "config/smoke.yaml").read_text()))
    rules = {"main": "evaluate_main", "fit": "evaluate_main", "knockout": "evaluate", "layout": "evaluate_layout",
             "frame": "evaluate_frame"}
    for experiment, rule in rules.items():
        policy, seed, task = experiment_cells(config, experiment)[-1]
        cell = f"results/eval/{experiment}/{policy}/seed{seed}/task{task}.jsonl"
        proc = snakemake("-n", "-p", cell, "--configfile", "config/smoke.yaml", cwd=workdir)
        counts = job_counts(proc.stdout)
        assert evaluation_jobs(counts) == counts[rule] == 1, (experiment, counts)
        (command,) = evaluate_commands(proc.stdout)
        assert f" --task {task} --seed {seed} " in command and f"--policy results/train/{policy}/" in command
    layout_task_outside = "results/eval/layout/c0/seed0/task8.jsonl"  # smoke's layout.tasks: [0]
    proc = snakemake("-n", layout_task_outside, "--configfile", "config/smoke.yaml", cwd=workdir, check=False)
    assert proc.returncode != 0 and "MissingRuleException" in proc.stdout + proc.stderr


def test_analysis_and_videos_read_every_cell_the_evaluation_jobs_make(workdir):
    proc = snakemake("-n", "-p", "all", "--configfile", "config/smoke.yaml", cwd=workdir)
    made = {p for p in planned_outputs(proc.stdout) if p.startswith("results/eval/") and p.endswith(".jsonl")}
    analyzed = analyze_command(proc.stdout).split("geocond analyze ")[1].split(" --")[0].split()
    assert len(analyzed) == len(set(analyzed)) and set(analyzed) == made
    filmed = {p for line in proc.stdout.splitlines() if "geocond videos " in line
              for p in line.split("geocond videos ")[1].split(" --size")[0].split()}
    assert filmed and filmed <= made


def group_jobs(output: str) -> list[tuple[str, list[str]]]:
    """Each group job a dry-run plans: its group's name and its records files."""
    groups, current = [], None
    for line in output.splitlines():
        if "Group job " in line:
            current = []
            groups.append((line.split("Group job ")[1].split(" ")[0], current))
        elif line.startswith(("rule ", "localrule ")):
            current = None
        elif current is not None and line.strip().startswith("output: "):
            current += [p for p in line.strip().removeprefix("output: ").split(", ") if p.endswith(".jsonl")]
    return groups


def slurm_group_components() -> list[str]:
    """The --group-components lines the SLURM profile documents (commented out there)."""
    lines = (ROOT / "profiles/slurm/config.yaml").read_text().splitlines()
    start = lines.index("# group-components:")
    block = [line.removeprefix("#") for line in lines[start:] if line.startswith(("# group-components:", "#   - "))]
    return yaml.safe_load("\n".join(block))["group-components"]


def test_the_slurm_profiles_groups_hold_the_cells_of_one_experiment_policy_and_seed(tmp_path, workdir):
    """profiles/slurm/config.yaml's group-components, uncommented: each group job holds at most N
    cells, all of one (experiment, policy, seed), and every cell is in one. Without them, and in
    local runs, every cell is a job of its own."""
    components = slurm_group_components()
    n = {int(c.rsplit("=", 1)[1]) for c in components}
    assert len(n) == 1 and n.pop() == 3
    profile = yaml.safe_load((ROOT / "profiles/slurm/config.yaml").read_text())
    (tmp_path / "grouped").mkdir()
    (tmp_path / "grouped/config.yaml").write_text(yaml.safe_dump({**profile, "group-components": components}))
    args = ["-n", "all", "--configfile", "config/cpu-study.yaml"]
    grouped = snakemake(*args, "--workflow-profile", str(tmp_path / "grouped"), cwd=workdir).stdout
    groups = group_jobs(grouped)
    cells = [c for _, g in groups for c in g]
    made = [p for p in planned_outputs(grouped) if p.startswith("results/eval/") and p.endswith(".jsonl")]
    assert sorted(cells) == sorted(made) and len(made) == 54 + 54 + 8 + 6 + 3
    for name, files in groups:
        policies = {tuple(f.split("/")[2:5]) for f in files if not f.startswith("results/eval/fit/")}
        assert len(policies) == 1 and 1 <= len({f.replace("/fit/", "/main/") for f in files}) <= 3, (name, files)
        experiment, policy, seed = policies.pop()
        assert name.startswith(f"eval-{experiment}") and name.endswith(f"-{policy}-seed{seed.removeprefix('seed')}")
    # main+fit of a policy: 3 tasks in one group job; the training jobs stay jobs of their own
    assert len([name for name, _ in groups if name.startswith("eval-main+fit-")]) == 6 * 3
    assert job_counts(grouped) == job_counts(snakemake(*args, cwd=workdir).stdout)
    ungrouped = group_jobs(snakemake(*args, "--workflow-profile", "profiles/slurm", cwd=workdir).stdout)
    assert len(ungrouped) == 54 + 8 + 6 + 3 and all(len({f.replace("/fit/", "/main/") for f in g}) == 1
                                                  for _, g in ungrouped)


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
                            layout={"conditions": ["c0", "c3"], "seed": 0, "tasks": [0], "shifts_cm": [0, 5]},
                            knockout={"conditions": [], "seeds": [0], "modes": ["zero"]},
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


def test_cpu_study_dry_run_plans_the_papers_episode_counts(workdir):
    proc = snakemake("-n", "-p", "all", "--configfile", "config/cpu-study.yaml", cwd=workdir)
    counts, out = job_counts(proc.stdout), proc.stdout
    assert counts["demos"] == 3 and "--n 45 " in out  # scripted: 35 train + 10 held out per task
    assert "--n-train 35 --n-heldout 10" in out
    assert counts["train"] == 6 * 3 and counts["train_state_policy"] == 3
    # main: 6 conditions x 3 seeds x tasks 0/4/8, each cell every held-out state (10): 540 episodes;
    # layout: 4 conditions x tasks 0, 4 (x 10 held-out = 20 per shift); knockout: f0, f0-shuffled, seed 0
    assert planned_cells(out) == {"main": 54, "fit": 54, "layout": 4 * 2, "knockout": 2 * 3, "frame": 3}
    fit_commands = [line for line in out.splitlines() if "geocond evaluate --experiment main fit " in line]
    assert len(fit_commands) == 54 and all("--episodes all 3 " in line for line in fit_commands)
    assert counts["evaluate_main"] == 54 and counts["evaluate"] == 6 and counts["evaluate_layout"] == 8
    assert out.count("--variants 0 45 90 --episodes 10") == 3  # 3 policies x 3 angles x 10 training states
    assert '"steps":3000' in out and '"steps":1200' in out  # the study's and the state policies' budgets
    assert '"input_proj_bias":false' in out and '"prev_action_steps":7' in out  # the paper's policy inputs


def test_powered_cpu_study_dry_run_plans_six_seeds_fifteen_held_out_states_and_the_papers_inputs(workdir):
    from geocond.analysis.stats import detectable_difference_pp

    proc = snakemake("-n", "-p", "all", "--configfile", "config/cpu-study.yaml", "config/cpu-study-powered.yaml",
                     cwd=workdir)
    counts, out = job_counts(proc.stdout), proc.stdout
    assert counts["demos"] == 3 and "--n 47 " in out  # 32 train + 15 held out: the states the expert solves in every task
    assert "--n-train 32 --n-heldout 15" in out
    assert counts["train"] == 6 * 6 and counts["train_state_policy"] == 3
    # 6 conditions x 6 seeds x 3 tasks x 15 held-out states = 270 pairs per condition
    assert planned_cells(out) == {"main": 108, "fit": 108, "layout": 4 * 2, "knockout": 2 * 3, "frame": 3}
    train_commands = [line for line in out.splitlines() if "geocond train --policy " in line
                      and "--policy state-" not in line]
    assert len(train_commands) == 36
    assert all('"prev_action_steps":7' in line and '"input_proj_bias":false' in line for line in train_commands)
    # at the discordance the paper's contrasts had (up to 34%), 270 pairs detect 10 pp or less
    assert detectable_difference_pp(6 * 3 * 15, 0.30) <= 10.0


def test_supplied_records_run_only_the_analysis(tmp_path, workdir):
    (tmp_path / "recs").mkdir()
    (tmp_path / "recs" / "main.jsonl").write_text("{}\n")
    override = write_config(tmp_path, analysis={"records_dir": str(tmp_path / "recs"), "baseline": "c0", "contrasts": []})
    counts = job_counts(snakemake("-n", "all", "--configfile", override, cwd=workdir).stdout)
    assert counts == {"all": 1, "analyze": 1, "keep_last_good_analysis": 1}


def planned_outputs(output: str) -> list[str]:
    """Every output of every job a dry-run plans."""
    return [path for line in output.splitlines() if line.strip().startswith("output: ")
            for path in line.strip().removeprefix("output: ").split(", ")]


def test_supplied_records_keep_their_last_good_analysis_apart_from_the_workflows(tmp_path, workdir):
    """An analysis of supplied records plans no job that writes the workflow's
    results/analysis-last-good: it keeps its last good analysis in a folder of its own per records
    folder (named after it), and the workflow's own records still keep theirs where they were."""
    folders = [tmp_path / "a" / "recs", tmp_path / "b" / "recs"]  # the same name, two datasets
    kept = []
    for folder in folders:
        folder.mkdir(parents=True)
        (folder / "main.jsonl").write_text("{}\n")
        override = write_config(tmp_path, analysis={"records_dir": str(folder), "baseline": "c0", "contrasts": []})
        proc = snakemake("-n", "all", "--configfile", override, cwd=workdir)
        outputs = planned_outputs(proc.stdout)
        assert "results/analysis-last-good" not in outputs, proc.stdout
        (mine,) = [p for p in outputs if "last-good" in p]
        assert mine.startswith("results/analysis-last-good-supplied/recs-"), mine
        kept.append(mine)
        # Named explicitly, the workflow's folder is no target a supplied-records config can make.
        proc = snakemake("-n", "results/analysis-last-good", "--configfile", override, cwd=workdir, check=False)
        assert proc.returncode != 0
        assert "No rule to produce results/analysis-last-good " in proc.stdout + proc.stderr, proc.stdout
    assert kept[0] != kept[1]
    assert "results/analysis-last-good" in planned_outputs(snakemake("-n", "all", cwd=workdir).stdout)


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
        # what the schema cannot say (geocond.workflow_config)
        ({"frame": {"task": 5}}, "config frame.task: 5 is not in study.tasks"),
        ({"layout": {"tasks": [0, 9]}}, "config layout.tasks: [9] is not in study.tasks"),
        ({"analysis": {"baseline": "state-abs"}}, "config analysis.baseline: 'state-abs' is not in study.conditions"),
        ({"analysis": {"contrasts": [["f0", "c9"]]}}, "config analysis.contrasts[0]: ['c9']"),
        ({"data": {"n_train": 7}}, "config data.n_train: 7 training demos per task"),
        ({"data": {"demos_per_task": 45, "n_train": 45, "n_heldout": 10}}, "config data.n_train + data.n_heldout"),
        ({"frame": {"n_states": 5}}, "config frame.n_states: 5 initial states per cell"),
        ({"train": {"log_every": 30}}, "config train.checkpoint_every: 400 must be a multiple of train.log_every (30)"),
        ({"condition_overrides": {"f0": {"train": {"checkpoint_every": 15}}}},
         "config condition_overrides.f0.train.checkpoint_every: 15"),
        ({"videos": {"experiments": ["main", "knockout"]}},
         "config videos.experiments: ['knockout'] is not in geocond.workflow_config.VIDEO_SELECTIONS"),
        ({"videos": {"size": 255}}, "size"),  # H.264 needs even sizes
    ],
)
def test_invalid_config_stops_the_run_naming_the_key(tmp_path, workdir, section, expected):
    proc = snakemake("-n", "all", "--configfile", write_config(tmp_path, **section), cwd=workdir, check=False)
    assert proc.returncode != 0
    assert expected in proc.stdout + proc.stderr
    assert "Job stats" not in proc.stdout + proc.stderr  # stopped before any job was planned


# Snakemake lints every shell rule that declares no conda environment or container; the workflow's
# one environment is the .venv scripts/install.sh makes (README, "Quick start"), so that lint is
# expected and every other one is a failure.
SOFTWARE_LINT = "Specify a conda environment or container for each rule."


def test_workflow_has_no_lint_but_the_venv_it_runs_in():
    proc = snakemake("--lint", check=False)
    output = proc.stdout + proc.stderr
    lints = [line.strip()[2:].rstrip(":") for line in output.splitlines() if line.startswith("    * ")]
    linted = [line for line in output.splitlines() if line.startswith("Lints for ")]
    assert lints and set(lints) == {SOFTWARE_LINT}, output
    assert all(line.startswith("Lints for rule ") for line in linted), output  # no Snakefile lints
    assert len(linted) == len(lints)  # one lint per rule


def test_workflow_files_are_snakefmt_formatted():
    """snakefmt (pinned in requirements.txt, settings in pyproject.toml) leaves every file unchanged."""
    snakefmt = Path(sys.executable).parent / "snakefmt"
    files = ["Snakefile", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "workflow/rules").glob("*.smk"))]
    proc = subprocess.run([str(snakefmt), "--check", "--diff", *files], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def render_report_text(config: dict) -> str:
    """workflow/report/workflow.rst as Snakemake renders the `report:` text: Jinja, then reStructuredText."""
    from docutils.core import publish_parts
    from jinja2 import Environment

    text = (ROOT / "workflow/report/workflow.rst").read_text()
    jinja = Environment(trim_blocks=True, lstrip_blocks=True)  # as snakemake.report sets it up
    rst = jinja.from_string(text).render(snakemake=type("Snakemake", (), {"config": config}))
    return publish_parts(rst, writer="html", settings_overrides={"report_level": 2})["html_body"]


@pytest.mark.parametrize("records_dir", [None, "supplied"])
def test_report_opens_on_a_description_of_the_study_and_its_categories(records_dir):
    from snakemake.utils import update_config

    assert 'report: "workflow/report/workflow.rst"' in (ROOT / "Snakefile").read_text()
    config = yaml.safe_load((ROOT / "config/config.yaml").read_text())
    update_config(config, {"analysis": {"records_dir": records_dir}})
    html = render_report_text(config)
    assert "system-message" not in html, html  # no reStructuredText warning or error
    for category in ("Analysis", "Tables", "Figures", "Training", "Videos", "Trajectories"):
        assert f"<strong>{category}</strong>" in html, category
    this_run = "conditions c0, c1, c2, f0, f0-shuffled, b1; seeds" if records_dir is None else "supplied records"
    assert this_run in " ".join(html.split())


# ---- --config on the command line -------------------------------------------------------------
def test_nested_command_line_values_are_typed(workdir):
    """`--config train='{steps: 5}'` sets an integer (Snakemake alone passes the string '5')."""
    target = "results/train/f0/seed0/summary.json"
    proc = snakemake("-n", "-p", target, "--config", "train={steps: 5, lr: 0.002}", cwd=workdir)
    assert '"steps":5' in proc.stdout and '"lr":0.002' in proc.stdout
    assert '"log_every":50' in proc.stdout  # a nested override changes only the keys it names


def test_command_line_null_is_null_not_the_string(tmp_path, workdir):
    (tmp_path / "recs").mkdir()
    (tmp_path / "recs" / "main.jsonl").write_text("{}\n")
    supplied = write_config(tmp_path, analysis={"records_dir": str(tmp_path / "recs"), "baseline": "c0",
                                                "contrasts": []})
    proc = snakemake("-n", "all", "--configfile", supplied, "--config", "analysis={records_dir: null}", cwd=workdir)
    assert job_counts(proc.stdout)["train"] == 18  # the workflow's own records again


# ---- paths with spaces --------------------------------------------------------------------------
def test_every_rule_quotes_its_files_in_the_shell():
    """Each {input}, {output} and {log} in a shell command is formatted with :q (shell-quoted)."""
    import re

    for path in sorted((ROOT / "workflow/rules").glob("*.smk")):
        for field in re.findall(r"\{(?:input|output|log|params\.out)[^{}]*\}", path.read_text()):
            assert field.endswith(":q}"), (path.name, field)


def test_dry_run_prints_quoted_paths_with_spaces(tmp_path, workdir):
    records = tmp_path / "my records"
    records.mkdir()
    (records / "main.jsonl").write_text("{}\n")
    demos = tmp_path / "libero spatial"
    demos.mkdir()
    (demos / "a_demo.hdf5").write_bytes(b"placeholder: a dry-run only checks that inputs exist")
    supplied = write_config(tmp_path, analysis={"records_dir": str(records), "baseline": "c0", "contrasts": []})
    proc = snakemake("-n", "-p", "all", "--configfile", supplied, cwd=workdir)
    assert f"geocond analyze '{records}/main.jsonl' --out results/analysis" in proc.stdout
    official = write_config(tmp_path, data={"official_dir": str(demos)})
    proc = snakemake("-n", "-p", "all", "--configfile", "config/paper.yaml", official, cwd=workdir)
    assert f"--demos '{demos}/a_demo.hdf5' --n-train" in proc.stdout


def run_snakemake(workdir, *args):
    """A real (not dry) run; rules call the `geocond` console script of the interpreter running the tests."""
    import os

    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    return subprocess.run([*SNAKEMAKE, "-c1", *args], cwd=workdir, capture_output=True, text=True, env=env)


def test_manifest_is_made_and_verified_in_folders_with_spaces(tmp_path):
    import numpy as np

    from fixtures.demos import write_fake

    workdir = copy_workflow(tmp_path / "work dir")
    demos = tmp_path / "official demos"
    demos.mkdir()
    rng = np.random.default_rng(0)
    for task in (0, 4):
        write_fake(demos / f"task {task}_demo.hdf5", task, 6, rng)  # n_train + n_heldout of the default
    official = write_config(tmp_path, data={"source": "official", "official_dir": str(demos)})
    proc = run_snakemake(workdir, "results/data/manifest.verified", "--configfile", official)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    manifest = json.loads((workdir / "results/data/manifest.json").read_text())
    listed = sorted(f["path"] for f in manifest["files"])
    assert listed == [str(demos / "task 0_demo.hdf5"), str(demos / "task 4_demo.hdf5")]
    assert (workdir / "results/data/manifest.verified").is_file()


# ---- the last good analysis ---------------------------------------------------------------------
def test_rejected_analysis_keeps_the_last_good_one(tmp_path):
    """Snakemake deletes results/analysis/summary.json before a rerun; a rejected rerun leaves the
    previous accepted analysis of the same records in their last-good folder (supplied records:
    results/analysis-last-good-supplied/<folder>-<hash>/), and the workflow's own is never touched."""
    from fixtures.analysis_records import good, grid, write

    workdir = copy_workflow(tmp_path / "work dir")
    records = tmp_path / "my records"
    records.mkdir()
    write(records / "main.jsonl", grid())
    supplied = write_config(tmp_path, analysis={"records_dir": str(records), "baseline": "c0", "contrasts": []})
    # The workflow's own last good analysis (another dataset) is not the supplied records' to replace.
    own = workdir / "results/analysis-last-good"
    own.mkdir(parents=True)
    (own / "summary.json").write_text('{"records": "the workflow\'s own"}')
    first = run_snakemake(workdir, "all", "--configfile", supplied)
    assert first.returncode == 0, first.stdout + first.stderr
    summary = (workdir / "results/analysis/summary.json").read_text()
    (kept,) = (workdir / "results/analysis-last-good-supplied").iterdir()
    assert kept.name.startswith("my_records-")
    assert (kept / "summary.json").read_text() == summary
    assert sorted(p.name for p in (kept / "tables").iterdir()) == sorted(
        p.name for p in (workdir / "results/analysis/tables").iterdir())

    rejected = good("f0", 1, 0, 5)
    rejected["task"] = "0"  # a string: the analysis rejects the record
    write(records / "more.jsonl", [rejected])
    second = run_snakemake(workdir, "all", "--configfile", supplied)
    assert second.returncode != 0
    assert not (workdir / "results/analysis/summary.json").exists()
    assert (kept / "summary.json").read_text() == summary
    assert sorted(p.name for p in own.iterdir()) == ["summary.json"]
    assert (own / "summary.json").read_text() == '{"records": "the workflow\'s own"}'


# ---- the device -------------------------------------------------------------------------------
def test_a_cuda_device_missing_here_stops_the_run_before_any_job(tmp_path):
    workdir = copy_workflow(tmp_path)
    (tmp_path / "recs").mkdir()
    (tmp_path / "recs" / "main.jsonl").write_text("{}\n")
    supplied = write_config(tmp_path, device="cuda:99",
                            analysis={"records_dir": str(tmp_path / "recs"), "baseline": "c0", "contrasts": []})
    proc = run_snakemake(workdir, "all", "--configfile", supplied)
    assert proc.returncode != 0
    assert "config device: 'cuda:99' requested but" in proc.stdout + proc.stderr
    assert not (workdir / "results/analysis").exists() and not (workdir / "results/logs").exists()
