"""The smoke config through `snakemake --executor slurm` on a real one-node SLURM cluster.

scripts/slurm_local.sh installs and starts the cluster (munge, MariaDB, slurmdbd, slurmctld, slurmd);
the workflow profile is profiles/slurm/config.yaml with only its partition and account replaced. One
training job is cancelled with `scancel` while it runs; the profile's `retries:` must bring the
workflow to the end, with the same episode records as a local `-j2` run. Those runs are marked slow
(`pytest -m slow`); the profile's dry-run at the end needs no cluster and runs in CI.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from conftest import ROOT, copy_workflow
from fixtures.workflow_runs import job_counts

SMOKE = "config/smoke.yaml"
SCRIPT = ROOT / "scripts/slurm_local.sh"
PARTITION, ACCOUNT = "local", "geocond"   # the script's defaults
# The GPU rules ask for one GPU each, as in the paper profile (config/paper.yaml); the test node's
# GPUs are placeholders, so the jobs still run on the CPU (device: auto) and compute what a local run does.
GPU_CONFIG = "resources={gpu: 1}"
# a rule's job has a number, a group job (an evaluation cell: workflow/rules/common.smk) a UUID
SUBMITTED = re.compile(r"Job (\S+) has been submitted with SLURM jobid (\d+) \(log: (\S+)\)\.")
SACCT_FIELDS = ("JobIDRaw", "State", "ReqMem", "ReqCPUS", "Timelimit", "ReqTRES", "Comment", "WorkDir", "Start")


def run_script(command: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), command], capture_output=True, text=True)


@pytest.fixture(scope="module")
def cluster():
    """The local cluster, up; stopped afterwards only when this test started it."""
    was_up = run_script("status").returncode == 0
    started = run_script("start")
    assert started.returncode == 0, f"slurm_local.sh start failed:\n{started.stdout}\n{started.stderr}"
    yield
    if not was_up:
        stopped = run_script("stop")
        assert stopped.returncode == 0, stopped.stderr


def job_env() -> dict:
    # Rules call the `geocond` console script of this interpreter; sbatch --export=ALL hands this
    # PATH (and PYTHONPATH) to every SLURM job.
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}


def cluster_profile(folder: Path) -> Path:
    """profiles/slurm/config.yaml with this cluster's partition and account, and nothing else changed."""
    profile = yaml.safe_load((ROOT / "profiles/slurm/config.yaml").read_text())
    profile["default-resources"].update(slurm_partition=PARTITION, slurm_account=ACCOUNT)
    (folder / "config.yaml").parent.mkdir(parents=True, exist_ok=True)
    (folder / "config.yaml").write_text(yaml.safe_dump(profile, sort_keys=False))
    return folder


def squeue_jobs() -> list[dict]:
    out = subprocess.run(["squeue", "-h", "-o", "%i|%k|%T|%Z"], capture_output=True, text=True).stdout
    return [dict(zip(("id", "comment", "state", "workdir"), line.split("|"))) for line in out.splitlines() if line]


def cancel_first_running_training_job(workdir: Path, proc: subprocess.Popen, cancelled: list) -> None:
    """scancel the first `train` job of this workflow seen running for a few seconds (it has started
    geocond by then), once."""
    running_since = {}
    while proc.poll() is None:
        for job in squeue_jobs():
            if job["comment"].startswith("rule_train_wildcards") and job["state"] == "RUNNING" \
                    and Path(job["workdir"]) == workdir:
                first_seen = running_since.setdefault(job["id"], time.monotonic())
                if time.monotonic() - first_seen >= 3:
                    subprocess.run(["scancel", job["id"]], check=True)
                    cancelled.append(job["id"])
                    return
        time.sleep(0.5)


def final_accounting(ids: list[str], wait_s: float = 60) -> dict[str, dict]:
    """sacct's record of each job, once every one has its final state (slurmdbd may lag a moment
    behind the controller)."""
    deadline = time.monotonic() + wait_s
    while True:
        sacct = subprocess.run(["sacct", "-X", "-P", "-n", "-j", ",".join(ids), "-o", ",".join(SACCT_FIELDS)],
                               capture_output=True, text=True, check=True).stdout
        accounting = {row["JobIDRaw"]: row for row in (dict(zip(SACCT_FIELDS, line.split("|")))
                                                       for line in sacct.splitlines() if line)}
        unfinished = [i for i in ids if i not in accounting or accounting[i]["State"] in ("PENDING", "RUNNING")]
        if not unfinished or time.monotonic() > deadline:
            return accounting
        time.sleep(2)


@pytest.fixture(scope="module")
def slurm_run(cluster, tmp_path_factory):
    base = tmp_path_factory.mktemp("slurm")
    workdir = copy_workflow(base)
    profile = cluster_profile(base / "profile")
    args = [sys.executable, "-m", "snakemake", "all", "--workflow-profile", str(profile), "-j2", "--verbose",
            # Keep every job's SLURM log (the plugin deletes those of successful jobs) and check job
            # states from 5 s after a submission on (default 40 s): both concern this test, not the profile.
            "--slurm-keep-successful-logs", "--slurm-init-seconds-before-status-checks", "5",
            "--configfile", SMOKE, "--config", GPU_CONFIG]
    started = time.monotonic()
    with open(base / "snakemake.out", "w") as out, open(base / "snakemake.err", "w") as err:
        proc = subprocess.Popen(args, cwd=workdir, stdout=out, stderr=err, text=True, env=job_env())
        cancelled: list[str] = []
        watcher = threading.Thread(target=cancel_first_running_training_job, args=(workdir, proc, cancelled))
        watcher.start()
        try:
            rc = proc.wait(timeout=2700)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = "killed after 45 min"
        watcher.join()
    stdout, stderr = (base / "snakemake.out").read_text(), (base / "snakemake.err").read_text()
    assert rc == 0, f"snakemake --executor slurm failed:\n{stdout[-3000:]}\n{stderr[-6000:]}"
    print(f"[slurm] smoke run through SLURM: {time.monotonic() - started:.0f} s")
    submissions = [dict(jobid=m[1], slurm_id=m[2], log=Path(m[3])) for m in SUBMITTED.finditer(stderr + stdout)]
    accounting = final_accounting([s["slurm_id"] for s in submissions])
    sbatch_calls = [line.split("sbatch call: ", 1)[1] for line in stderr.splitlines() if "sbatch call: " in line]
    return dict(workdir=workdir, output=stdout + stderr, submissions=submissions, accounting=accounting,
                cancelled=cancelled, sbatch_calls=sbatch_calls)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    workdir = copy_workflow(tmp_path_factory.mktemp("local"))
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-j2", "all", "--configfile", SMOKE],
                          cwd=workdir, capture_output=True, text=True, env=job_env())
    assert proc.returncode == 0, f"local run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    print(f"[slurm] the same smoke run locally (-j2): {time.monotonic() - started:.0f} s")
    return dict(workdir=workdir, output=proc.stdout + proc.stderr)


def job_name(log: Path) -> str:
    """The plugin's name of a job from its log path: ``<rule>`` from
    .snakemake/slurm_logs/rule_<rule>/<wildcards>/<jobid>.log, ``<group>_<rule>`` from
    .snakemake/slurm_logs/group_<group>_<rule>/<jobid>.log (a group job)."""
    part = next(part for part in log.parts if part.startswith(("rule_", "group_")))
    return part.split("_", 1)[1]


def rule_of(log: Path) -> str:
    """The rule of a job from its log path (a group's names have no underscore: its rule follows the first)."""
    part = next(part for part in log.parts if part.startswith(("rule_", "group_")))
    return part.split("_", 1)[1] if part.startswith("rule_") else part.split("_", 2)[2]


def without_wall_times(value):
    if isinstance(value, dict):
        return {k: without_wall_times(v) for k, v in value.items() if k != "wall_s"}
    if isinstance(value, list):
        return [without_wall_times(v) for v in value]
    return value


def episode_records(workdir: Path) -> dict[str, list[dict]]:
    return {str(p.relative_to(workdir)): [without_wall_times(json.loads(line)) for line in p.read_text().splitlines() if line]
            for p in sorted((workdir / "results/eval").rglob("*.jsonl"))}


@pytest.mark.sim
@pytest.mark.slow
def test_every_job_ran_as_a_slurm_job_with_its_log_where_the_plugin_puts_it(slurm_run, local_run):
    workdir, accounting = slurm_run["workdir"], slurm_run["accounting"]
    completed = [s for s in slurm_run["submissions"] if accounting[s["slurm_id"]]["State"] == "COMPLETED"]
    # The same jobs as the local run, each once through SLURM, except the two that never leave the
    # submitting machine: the target `all` and the localrule that copies the last good analysis.
    expected = {rule: n for rule, n in job_counts(local_run["output"]).items() if rule not in ("all", "keep_last_good_analysis")}
    ran = {}
    for s in completed:
        ran[rule_of(s["log"])] = ran.get(rule_of(s["log"]), 0) + 1
    assert ran == expected
    assert job_counts(slurm_run["output"]) == job_counts(local_run["output"])
    for s in slurm_run["submissions"]:
        row = accounting[s["slurm_id"]]
        assert Path(row["WorkDir"]) == workdir
        assert s["log"].is_file() and s["log"].is_relative_to(workdir / ".snakemake/slurm_logs")
        assert s["log"].name == f"{s['slurm_id']}.log" and row["Comment"].startswith(f"rule_{job_name(s['log'])}")


@pytest.mark.sim
@pytest.mark.slow
def test_episode_records_equal_a_local_runs_in_every_field_but_wall_time(slurm_run, local_run):
    through_slurm, local = episode_records(slurm_run["workdir"]), episode_records(local_run["workdir"])
    assert through_slurm and sum(map(len, through_slurm.values())) > 0
    assert through_slurm == local
    def summary(w):
        return json.loads((w / "results/analysis/summary.json").read_text())
    assert summary(slurm_run["workdir"]) == summary(local_run["workdir"])


@pytest.mark.sim
@pytest.mark.slow
def test_a_training_job_cancelled_while_running_is_retried_and_the_workflow_completes(slurm_run, local_run):
    assert len(slurm_run["cancelled"]) == 1, "no training job was seen running to cancel"
    accounting = slurm_run["accounting"]
    cancelled = accounting[slurm_run["cancelled"][0]]
    assert cancelled["State"].startswith("CANCELLED") and cancelled["Start"] not in ("", "Unknown", "None")
    retries = [row for row in accounting.values()
               if row["Comment"] == cancelled["Comment"] and int(row["JobIDRaw"]) > int(cancelled["JobIDRaw"])]
    assert [row["State"] for row in retries] == ["COMPLETED"]
    # Every training summary, the retried run's too, equals the local run's (times aside): the
    # cancelled attempt left nothing that changed the result.
    def summaries(w):
        return {str(p.relative_to(w)): without_wall_times(json.loads(p.read_text()))
                for p in sorted((w / "results/train").rglob("summary.json"))}
    assert summaries(slurm_run["workdir"]) == summaries(local_run["workdir"])
    assert (slurm_run["workdir"] / "results/analysis/summary.json").is_file()


def minutes(timelimit: str) -> int:
    """sacct's Timelimit ([D-]HH:MM:SS) in minutes."""
    days, _, hms = timelimit.rpartition("-")
    h, m, s = map(int, hms.split(":"))
    return int(days or 0) * 1440 + h * 60 + m + (s > 0)


@pytest.mark.sim
@pytest.mark.slow
def test_memory_cpus_runtime_and_gpus_reach_sbatch(slurm_run):
    profile = yaml.safe_load((ROOT / "profiles/slurm/config.yaml").read_text())
    config = yaml.safe_load((slurm_run["workdir"] / "config/config.yaml").read_text())
    config_resources = {**config["resources"], **(yaml.safe_load((slurm_run["workdir"] / SMOKE).read_text()).get("resources") or {})}
    defaults, per_rule = profile["default-resources"], profile["set-resources"]
    expected = {  # rule -> (mem_mb, cpus, runtime minutes, GPU model or None)
        "train": (config_resources["train_mem_mb"], per_rule["train"]["cpus_per_task"], per_rule["train"]["runtime"],
                  per_rule["train"]["gpu_model"]),
        "evaluate": (config_resources["evaluate_mem_mb"], per_rule["evaluate"]["cpus_per_task"], defaults["runtime"],
                     per_rule["evaluate"]["gpu_model"]),
        "evaluate_main": (config_resources["evaluate_mem_mb"], per_rule["evaluate_main"]["cpus_per_task"],
                          defaults["runtime"], per_rule["evaluate_main"]["gpu_model"]),
        "demos": (defaults["mem_mb"], 1, defaults["runtime"], None),
        "analyze": (defaults["mem_mb"], 1, defaults["runtime"], None),
    }
    by_rule = {}
    for s in slurm_run["submissions"]:
        by_rule.setdefault(rule_of(s["log"]), []).append(slurm_run["accounting"][s["slurm_id"]])
    for rule, (mem_mb, cpus, runtime, gpu_model) in expected.items():
        assert by_rule[rule], rule
        for row in by_rule[rule]:
            assert row["ReqMem"] == f"{mem_mb}M", (rule, row)
            assert int(row["ReqCPUS"]) == cpus, (rule, row)
            assert minutes(row["Timelimit"]) == runtime, (rule, row)
            tres = dict(item.split("=", 1) for item in row["ReqTRES"].split(","))
            if gpu_model:
                assert tres.get(f"gres/gpu:{gpu_model}") == "1" and tres.get("gres/gpu") == "1", (rule, row)
            else:
                assert "gres/gpu" not in tres, (rule, row)
    # The line the plugin builds for a training job with the profile's settings (docs/cluster.md).
    train_calls = [c for c in slurm_run["sbatch_calls"] if "--comment rule_train_wildcards" in c]
    assert train_calls
    call = train_calls[0].split(" --wrap=")[0]
    print(f"[slurm] sbatch line of a training job: {call}")
    for flag in (f"-A {ACCOUNT}", f"-p {PARTITION}", f"-t {per_rule['train']['runtime']}",
                 f"--mem {config_resources['train_mem_mb']}", f"--cpus-per-task={per_rule['train']['cpus_per_task']}",
                 f"--gpus={per_rule['train']['gpu_model']}:1"):
        assert flag in call, (flag, call)
    assert "--gres" not in call


def test_the_slurm_profile_names_only_options_the_installed_plugin_knows(workdir):
    """A dry-run through profiles/slurm: Snakemake refuses a profile key it (or the plugin) does not
    know, e.g. a misspelt `slurm-status-command`. Needs no cluster."""
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-n", "all", "--workflow-profile", "profiles/slurm",
                           "--configfile", SMOKE], cwd=workdir, capture_output=True, text=True, env=job_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    smoke = yaml.safe_load((workdir / SMOKE).read_text())["study"]
    assert job_counts(proc.stdout)["train"] == len(smoke["conditions"]) * len(smoke["seeds"])
