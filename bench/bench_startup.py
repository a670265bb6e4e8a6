"""Per-job start-up of the workflow's ``geocond`` commands: a "before" revision vs this tree.

Every job is a real ``geocond`` command of a Snakemake rule, run on small real inputs this script
builds itself, in a fresh ``python`` process per run (cwd: the inputs folder). Its start-up is the
wall time from starting the process until the job's first real work begins, or until it exits for
the jobs that are start-up and little else:

* light jobs (neither the simulator nor the host): ``manifest verify``, ``manifest make``,
  ``analyze`` (the paper's records of ``tests/fixtures/paper_records.py``), ``trajectories``: the
  whole job;
* torch jobs: ``train`` of the frame diagnostic's MLP and of c0 on the tiny host, ``vision-features``
  on the tiny host: until the training loop (``train_policy``) / the first encoded frame
  (``write_vision_features``) is entered;
* simulator jobs: ``demos``, ``cache``, ``evaluate`` (frame: the MLP; main: c0 on the tiny host),
  ``videos``: until the first episode starts (``run_expert``, ``replay_demo``, ``run_episode``,
  ``render_video``), i.e. imports plus building the scene and loading the policy.

Each run is a process of ``bench/startup_probe.py`` (the probe), which runs the command and patches
in the job's markers (``module:function``) as their modules are imported (the import itself is not
moved); the process exits when the first one is called. A job whose markers never fire (renamed in
the revision) is timed to its end and marked ``end*``. Each process also reports which of
:data:`HEAVY_MODULES` it had imported by then.

The simulator's compiled scenes (:mod:`geocond.sim.scene_cache`) live in a folder of the bench's
(``GEOCOND_SCENE_CACHE``), filled while the inputs are built: every tree's runs find it **warm**, as
a workflow's jobs after the first of a task do. The ``cold s`` column times this tree's simulator jobs
again, each run with an empty cache folder of its own (it compiles the scene and stores it). Jobs with
a start-up target (a host and simulator job to its first episode: at most 4 s) end the table with a
line each: warm, cold and before medians, their CPU seconds, the host's import floor (a process that
only imports torch and transformers' Qwen3.5 modeling module, timed in the same rounds), and whether
the target is met.

The "before" revision (``--before``, default ``dafab0e``) is checked out with ``git worktree add``
into a temporary folder and run with ``PYTHONPATH`` at its ``src`` (``--before-src DIR``: a source
folder instead; ``--before none``: this tree only); this tree with ``PYTHONPATH`` at ``src``. Both
run on the same inputs (built with this tree), interleaved run by run, and every cell is the median
of ``--repeats`` runs. ``before/after`` > 1: this tree starts faster.

    python bench/bench_startup.py                     # every job (builds sim inputs: ~1-2 min)
    python bench/bench_startup.py --jobs light        # only the jobs without simulator and host
    python bench/bench_startup.py --jobs "manifest verify" --before none --inputs /tmp/startup
    python bench/bench_startup.py --before HEAD~3 --repeats 5 --json startup.json
    python bench/bench_startup.py --list              # the jobs, their kinds and commands
    python bench/bench_startup.py --jobs "evaluate main c0 (tiny host)" --repeats 5   # the 4 s target

Wall times depend on what else runs on the machine: note ``uptime`` with the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from startup_probe import REPORT_PREFIX

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))  # the inputs are written with this tree's geocond
PROBE = Path(__file__).resolve().parent / "startup_probe.py"
HEAVY_MODULES = ("torch", "transformers", "peft", "libero", "robosuite", "mujoco", "statsmodels", "scipy.stats",
                 "matplotlib", "h5py")
TRAIN_STEPS = {"steps": 2, "batch_size": 2, "log_every": 1, "checkpoint_every": 2, "warmup_steps": 1}
TINY = {"source": "tiny"}
SIM = {"camera_size": 32, "max_steps": 20}
HOST_AND_SIM_TARGET_S = 4.0  # a host and simulator job, from its start to its first episode
SCENE_CACHE_ENV = "GEOCOND_SCENE_CACHE"  # geocond.sim.scene_cache.CACHE_ENV (its trees may lack the module)
SCENE_STORED = "[scene cache] stored"  # what a run logs when it compiled its scene and stored it
# What a host job cannot start without: torch and transformers' Qwen3.5 modeling module (timed for the target line).
HOST_IMPORT_FLOOR = "import torch, transformers.models.qwen3_5.modeling_qwen3_5"
# The training loop's entry: geocond.train.loop, in older trees geocond.train.trainer.
TRAIN_MARKERS = ("geocond.train.loop:train_policy", "geocond.train.trainer:train_policy")


@dataclass(frozen=True)
class Job:
    name: str
    argv: tuple[str, ...]  # geocond arguments, relative to the inputs folder; "{out}": a fresh folder
    markers: tuple[str, ...] = ()  # "module:function"s; the first one called ends the start-up
    kind: str = "light"  # light | torch | sim: which inputs it needs
    target_s: float | None = None  # the most seconds its start-up may take (warm scene cache)


def _settings(**sections) -> str:
    return json.dumps(sections, sort_keys=True)


JOBS: tuple[Job, ...] = (
    Job("manifest verify", ("manifest", "verify", "light/manifest.json")),
    Job("manifest make", ("manifest", "make", "--demos", "light/demos/task0.hdf5", "light/demos/task4.hdf5",
                          "--n-train", "3", "--n-heldout", "3", "--seed", "0", "--out", "{out}/manifest.json")),
    Job("analyze", ("analyze", "light/records/paper.jsonl", "--out", "{out}")),
    Job("trajectories", ("trajectories", "light/cells/eval", "--out", "{out}")),
    Job("train state-abs-mlp", ("train", "--policy", "state-abs-mlp", "--seed", "0", "--manifest", "sim/manifest.json",
                                "--cache", "sim/cache_task0.h5", "--settings", _settings(train=TRAIN_STEPS),
                                "--out", "{out}"), TRAIN_MARKERS, "torch"),
    Job("train c0 (tiny host)", ("train", "--policy", "c0", "--seed", "0", "--manifest", "sim/manifest.json",
                                 "--cache", "sim/cache_task0.h5", "--vision", "sim/vision_task0.h5",
                                 "--settings", _settings(backbone=TINY, train=TRAIN_STEPS), "--out", "{out}"),
        TRAIN_MARKERS, "torch"),
    Job("vision-features (tiny host)", ("vision-features", "--cache", "sim/cache_task0.h5",
                                        "--settings", _settings(backbone=TINY), "--out", "{out}/vision.h5"),
        ("geocond.model.vision:write_vision_features",), "torch"),
    Job("demos", ("demos", "--task", "0", "--n", "1", "--camera-size", str(SIM["camera_size"]),
                  "--out", "{out}/task0.hdf5"), ("geocond.data.expert:run_expert",), "sim"),
    Job("cache", ("cache", "--manifest", "sim/manifest.json", "--task", "0", "--settings", _settings(sim=SIM),
                  "--out", "{out}/cache.h5"), ("geocond.data.cache:replay_demo",), "sim"),
    Job("evaluate frame state-abs-mlp", ("evaluate", "--experiment", "frame", "--policy", "sim/train_mlp/policy",
                                         "--manifest", "sim/manifest.json", "--task", "0", "--seed", "0",
                                         "--variants", "0", "--episodes", "1", "--settings", _settings(sim=SIM),
                                         "--out", "{out}/task0.jsonl"), ("geocond.evaluate.rollout:run_episode",), "sim"),
    Job("evaluate main c0 (tiny host)", ("evaluate", "--experiment", "main", "--policy", "sim/train_c0/policy",
                                         "--manifest", "sim/manifest.json", "--task", "0", "--seed", "0",
                                         "--settings", _settings(backbone=TINY, sim=SIM), "--out", "{out}/task0.jsonl"),
        ("geocond.evaluate.rollout:run_episode",), "sim", target_s=HOST_AND_SIM_TARGET_S),
    Job("videos", ("videos", "sim/eval/frame/state-abs-mlp/seed0/task0.jsonl", "--out", "{out}"),
        ("geocond.evaluate.videos:render_video",), "sim"),
)
KINDS = ("light", "torch", "sim")


# ---------------------------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------------------------
def _synthetic_demos(path: Path, task: int, n: int, seed: int) -> None:
    """``n`` demonstrations of random content in the LIBERO HDF5 layout (for the manifest jobs)."""
    import numpy as np

    from geocond.data.hdf5 import Demo, write_demos

    rng = np.random.default_rng(seed)
    demos = []
    for i in range(n):
        T = 5 + i
        ee, ori = rng.normal(size=(T, 3)), rng.normal(size=(T, 3))
        demos.append(Demo(
            actions=rng.uniform(-1, 1, (T, 7)), states=rng.normal(size=(T, 92)), rewards=None, dones=None,
            obs={"ee_pos": ee, "ee_ori": ori, "ee_states": np.hstack([ee, ori]),
                 "gripper_states": rng.normal(size=(T, 2)), "joint_states": rng.normal(size=(T, 7))},
            images={cam: rng.integers(0, 255, (T, 8, 8, 3), dtype=np.uint8) for cam in ("agentview", "wrist")},
            robot_states=rng.normal(size=(T, 9)), poses=rng.normal(size=(T, 21)), init_state=rng.normal(size=92),
            init_state_id=i, seed=i, model_file="<mujoco/>"))
    write_demos(path, demos, task_id=task, instruction=f"task {task}", problem_name="libero_tabletop_manipulation",
                bddl_file_name=f"/nonexistent/task{task}.bddl", n_init_states=50)


def _trajectory_cells(root: Path) -> None:
    """Cells of records with their ``.traj.npz`` (straight EE paths), main and frame, for ``trajectories``."""
    import numpy as np

    from geocond.evaluate.trajectory_files import Trajectory, trajectory_path, write_trajectories
    from geocond.geometry import POSE
    from geocond.records import EpisodeRecord, identity_key

    def line(end_xy, steps=10):
        poses = np.zeros((steps + 1, POSE.dim), np.float32)
        s = np.linspace(0, 1, steps + 1)[:, None]
        ee = POSE.pos("ee")
        poses[:, ee.start:ee.start + 2] = (1 - s) * np.array([-0.2, 0.0]) + s * np.array(end_xy)
        actions = np.zeros((steps, 7), np.float32)
        actions[:, 6] = -1
        return Trajectory(actions, poses, np.zeros((steps + 1, 2), np.float32))

    cells = [("main", "c0", 0, None), ("main", "c0", 1, None), ("frame", "state-abs", 0, (0, 90)),
             ("frame", "state-rel", 0, (0, 90))]
    for experiment, policy, seed, levels in cells:
        path = root / f"eval/{experiment}/{policy}/seed{seed}/task0.jsonl"
        path.parent.mkdir(parents=True, exist_ok=True)
        records = [EpisodeRecord(experiment=experiment, condition=policy, seed=seed, task=0, episode=e,
                                 success=ok, reach=ok, grasp=ok, transport=ok, place=ok, min_ee_obj_dist=0.02,
                                 level=level, steps=10)
                   for e, ok in ((3, True), (5, False)) for level in (levels or (None,))]
        path.write_text("".join(r.to_line() for r in records))
        write_trajectories(trajectory_path(path), [(identity_key(r.to_json()), line((0.1 * i, 0.1)))
                                                   for i, r in enumerate(records)])


def build_light_inputs(root: Path) -> None:
    """Under ``root/light``: the paper's records, trajectory cells, two synthetic demo files and their manifest."""
    sys.path.insert(0, str(ROOT / "tests"))
    from fixtures.paper_records import paper_records, write_jsonl
    from geocond.data.manifest import make_manifest

    light = root / "light"
    write_jsonl(light / "records/paper.jsonl", paper_records())
    _trajectory_cells(light / "cells")
    for task in (0, 4):
        _synthetic_demos(light / f"demos/task{task}.hdf5", task, 6, seed=task)
    cwd = os.getcwd()
    os.chdir(root)  # the manifest lists the files relative to the folder the jobs run in
    try:
        make_manifest(["light/demos/task0.hdf5", "light/demos/task4.hdf5"], 3, 3, seed=0, out="light/manifest.json")
    finally:
        os.chdir(cwd)


def build_sim_inputs(root: Path, scene_cache: Path, log=print) -> None:
    """Under ``root/sim``, with this tree's geocond (the real simulator, the tiny host): one demo of
    task 0, its manifest, frame cache, vision features, two trained policies and one evaluated cell;
    task 0's compiled scene in ``scene_cache`` by the way."""
    steps = [
        ("demos", "--task", "0", "--n", "1", "--camera-size", str(SIM["camera_size"]), "--out", "sim/demos/task0.hdf5"),
        ("manifest", "make", "--demos", "sim/demos/task0.hdf5", "--n-train", "1", "--n-heldout", "2", "--seed", "0",
         "--out", "sim/manifest.json"),
        ("cache", "--manifest", "sim/manifest.json", "--task", "0", "--settings", _settings(sim=SIM),
         "--out", "sim/cache_task0.h5"),
        ("vision-features", "--cache", "sim/cache_task0.h5", "--settings", _settings(backbone=TINY),
         "--out", "sim/vision_task0.h5"),
        ("train", "--policy", "state-abs-mlp", "--seed", "0", "--manifest", "sim/manifest.json",
         "--cache", "sim/cache_task0.h5", "--settings", _settings(train=TRAIN_STEPS), "--out", "sim/train_mlp"),
        ("train", "--policy", "c0", "--seed", "0", "--manifest", "sim/manifest.json", "--cache", "sim/cache_task0.h5",
         "--vision", "sim/vision_task0.h5", "--settings", _settings(backbone=TINY, train=TRAIN_STEPS),
         "--out", "sim/train_c0"),
        ("evaluate", "--experiment", "frame", "--policy", "sim/train_mlp/policy", "--manifest", "sim/manifest.json",
         "--task", "0", "--seed", "0", "--variants", "0", "--episodes", "1", "--settings", _settings(sim=SIM),
         "--out", "sim/eval/frame/state-abs-mlp/seed0/task0.jsonl"),
    ]
    for argv in steps:
        log(f"[inputs] geocond {' '.join(argv[:2])} ...")
        proc = subprocess.run([sys.executable, "-m", "geocond.cli", *argv], cwd=root,
                              env=_env(ROOT / "src", scene_cache), capture_output=True, text=True)
        if proc.returncode:
            raise RuntimeError(f"geocond {' '.join(argv)} failed:\n{proc.stderr[-3000:]}")


# ---------------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------------
def _env(src: Path, scene_cache: Path | str) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           SCENE_CACHE_ENV: str(scene_cache)}
    env.pop("PYTHONSTARTUP", None)
    return env


@dataclass(frozen=True)
class Tree:
    """A geocond source folder to time, and with which scene cache: the bench's warm one, or (``cold``)
    an empty folder per run, for simulator jobs only (the others build no scene)."""

    src: Path
    cold: bool = False

    def times(self, job: Job) -> bool:
        return not self.cold or job.kind == "sim"


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def time_job(job: Job, src: Path, cwd: Path, scene_cache: Path) -> dict:
    """One fresh process of ``job`` with the geocond under ``src`` and the scene cache folder
    ``scene_cache``: {"seconds", "cpu_s", "scene_stored", "marker_reached", "imported"} (``cpu_s``: the
    process's user + system seconds, less sensitive than wall time to what else runs)."""
    out = Path(tempfile.mkdtemp(prefix="out-", dir=cwd))
    argv = [a.replace("{out}", str(out)) for a in job.argv]
    markers = [arg for marker in job.markers for arg in ("--marker", marker)]
    cmd = [sys.executable, str(PROBE), *markers, "--heavy", *HEAVY_MODULES, "--", *argv]
    cpu, start = _children_cpu_s(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, env=_env(src, scene_cache), capture_output=True, text=True)
    seconds, cpu = time.perf_counter() - start, _children_cpu_s() - cpu
    shutil.rmtree(out, ignore_errors=True)
    reports = [ln[len(REPORT_PREFIX):] for ln in proc.stderr.splitlines() if ln.startswith(REPORT_PREFIX)]
    if proc.returncode or not reports:
        raise RuntimeError(f"{job.name} ({src}): exit {proc.returncode}\n{proc.stderr[-3000:]}")
    return {"seconds": seconds, "cpu_s": cpu, "scene_stored": SCENE_STORED in proc.stderr, **json.loads(reports[-1])}


def time_host_import_floor(cwd: Path) -> dict:
    """One fresh process that imports only :data:`HOST_IMPORT_FLOOR`: {"seconds", "cpu_s"}."""
    env = _env(ROOT / "src", "off")  # it builds no scene
    cpu, start = _children_cpu_s(), time.perf_counter()
    subprocess.run([sys.executable, "-c", HOST_IMPORT_FLOOR], cwd=cwd, env=env, check=True, capture_output=True)
    return {"seconds": time.perf_counter() - start, "cpu_s": _children_cpu_s() - cpu}


def measure(jobs, trees: dict[str, Tree], cwd: Path, repeats: int, warm_cache: Path, log=print) -> list[dict]:
    """Per job and tree (label -> :class:`Tree`): the median start-up of ``repeats`` fresh processes,
    the trees interleaved run by run so that a change in the machine's load hits them alike. A job
    with a target also gets the host's import floor (``floor``), timed in the same rounds."""
    rows = []
    for job in jobs:
        labels = [label for label, tree in trees.items() if tree.times(job)]
        runs: dict[str, list[dict]] = {label: [] for label in labels}
        for _ in range(repeats):
            for label in labels:
                tree = trees[label]
                cache = Path(tempfile.mkdtemp(prefix="scenes-cold-", dir=cwd)) if tree.cold else warm_cache
                try:
                    runs[label].append(time_job(job, tree.src, cwd, cache))
                finally:
                    if tree.cold:
                        shutil.rmtree(cache, ignore_errors=True)
            if job.target_s is not None:
                runs.setdefault("floor", []).append(time_host_import_floor(cwd))
        row = {"job": job.name, "until": "first work" if job.markers else "end",
               "command": "geocond " + " ".join(job.argv), "target_s": job.target_s}
        for label, results in runs.items():
            row[label] = {"median_s": statistics.median(r["seconds"] for r in results),
                          "runs_s": [r["seconds"] for r in results],
                          "cpu_median_s": statistics.median(r["cpu_s"] for r in results)}
            if label != "floor":
                row[label] |= {"scene_stored": [r["scene_stored"] for r in results],
                               "marker_reached": all(r["marker_reached"] for r in results),
                               "imported": results[-1]["imported"]}
        rows.append(row)
        log(format_row(row, list(trees)))
    return rows


def speedup(row: dict, before: str = "before", after: str = "after") -> float:
    """before / after of the medians (> 1: ``after`` starts faster)."""
    return row[before]["median_s"] / row[after]["median_s"]


def _compared(labels: list[str]) -> list[str]:
    """The trees timed on every job (not the cold-cache ones): ``after``, or ``before`` and ``after``."""
    return [label for label in labels if label != "cold"]


def _until(row: dict, labels: list[str]) -> str:
    if row["until"] == "end":
        return "end"
    return "first work" if all(row[label]["marker_reached"] for label in labels if label in row) else "end*"


def _imported(row: dict, labels: list[str]) -> str:
    """The heavy modules the last tree imported, then those only the first imported, as ``-name``."""
    now, then = row[labels[-1]]["imported"], row[labels[0]]["imported"]
    return " ".join([",".join(now) or "-"] + [f"-{m}" for m in then if m not in now])


def format_header(labels: list[str]) -> str:
    """The table's header for one tree (``after``) or two (``before``, ``after``: with their ratio), then
    ``cold`` (this tree with an empty scene cache) where it is timed."""
    compared = _compared(labels)
    cells = [f"{'job':<30} {'until':<10}", *(f"{label + ' s':>9}" for label in compared)]
    if len(compared) == 2:
        cells.append(f"{'/'.join(compared):>12}")
    if "cold" in labels:
        cells.append(f"{'cold s':>9}")
    whose = f"{compared[-1]}; -: only {compared[0]}" if len(compared) == 2 else compared[0]
    return " ".join(cells) + f"  imported by the job ({whose})"


def format_row(row: dict, labels: list[str]) -> str:
    compared = _compared(labels)
    cells = [f"{row['job']:<30} {_until(row, labels):<10}", *(f"{row[label]['median_s']:>9.2f}" for label in compared)]
    if len(compared) == 2:
        cells.append(f"{speedup(row, *compared):>12.2f}")
    if "cold" in labels:
        cells.append(f"{row['cold']['median_s']:>9.2f}" if "cold" in row else f"{'-':>9}")
    return " ".join(cells) + "  " + _imported(row, compared)


def format_target(row: dict) -> str:
    """One line for a job with a start-up target: the medians (and CPU seconds) warm, cold and before,
    the host's import floor, and whether the warm start-up meets the target."""
    def cell(label, what):
        return f"{row[label]['median_s']:.2f} s {what} (CPU {row[label]['cpu_median_s']:.2f} s)"

    parts = [cell("after", "with a warm scene cache")]
    if "cold" in row:
        parts.append(cell("cold", "cold"))
    if "before" in row:
        parts.append(cell("before", "before"))
    parts.append(cell("floor", f"to {HOST_IMPORT_FLOOR!r} alone"))
    warm, target = row["after"]["median_s"], row["target_s"]
    missed = " (a warm run compiled its scene: the cache was not warm)" if any(row["after"]["scene_stored"]) else ""
    verdict = "met" if warm <= target and not missed else "not met"
    return f"start-up of {row['job']} to its first work: {'; '.join(parts)}; target {target:g} s: {verdict}{missed}"


# ---------------------------------------------------------------------------------------------
def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()


@contextmanager
def before_tree(before: str, before_src: Path | None, parent: Path):
    """The "before" tree's src folder (None: time this tree only) and what it is: ``before_src`` as
    given, or revision ``before`` as a detached git worktree under ``parent``, removed afterwards."""
    if before_src is not None:
        yield before_src.resolve(), str(before_src)
    elif before == "none":
        yield None, "none"
    else:
        dest = parent / "before"
        subprocess.run(["git", "worktree", "add", "--detach", "--quiet", str(dest), before], cwd=ROOT, check=True)
        try:
            yield dest / "src", f"{before} ({_git('rev-parse', '--short', before)})"
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(dest)], cwd=ROOT, check=False)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", default="dafab0e",
                    help="git revision to compare with (default dafab0e); none: time this tree only")
    ap.add_argument("--before-src", type=Path, default=None,
                    help="compare with the geocond of this source folder (a tree's src/) instead of --before")
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per job and tree (median)")
    ap.add_argument("--jobs", nargs="+", choices=[*KINDS, *(j.name for j in JOBS)], default=list(KINDS),
                    metavar="KIND_OR_JOB", help=f"kinds of job ({', '.join(KINDS)}) or job names (see --list)")
    ap.add_argument("--inputs", type=Path, default=None, help="build the inputs in this folder and keep them")
    ap.add_argument("--no-cold", action="store_true", help="time no simulator job with an empty scene cache")
    ap.add_argument("--list", action="store_true", help="print every job's kind, name and command, and exit")
    ap.add_argument("--json", default=None, help="also write the rows (every run's time) to this file")
    args = ap.parse_args(argv)
    if args.list:
        for job in JOBS:
            print(f"{job.kind:<6} {job.name:<30} geocond {' '.join(job.argv)}")
        return 0
    jobs = [j for j in JOBS if j.kind in args.jobs or j.name in args.jobs]
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        tmp = Path(tmp)
        inputs = args.inputs or tmp / "inputs"
        inputs.mkdir(parents=True, exist_ok=True)
        warm_cache = tmp / "scenes"  # filled while the sim inputs are built
        build_light_inputs(inputs)
        if any(j.kind != "light" for j in jobs):
            build_sim_inputs(inputs, warm_cache)
        with before_tree(args.before, args.before_src, tmp) as (before_src, before):
            trees = {} if before_src is None else {"before": Tree(before_src)}
            trees |= {"after": Tree(ROOT / "src")}
            if not args.no_cold and any(j.kind == "sim" for j in jobs):
                trees["cold"] = Tree(ROOT / "src", cold=True)
            print(f"before: {before}; after: this tree (HEAD {_git('rev-parse', '--short', 'HEAD')}) with a warm scene "
                  f"cache{'; cold: with an empty one' if 'cold' in trees else ''}; median of {args.repeats} runs; "
                  f"load average {os.getloadavg()[0]:.2f} at start")
            print(format_header(list(trees)))
            rows = measure(jobs, trees, inputs, args.repeats, warm_cache)
            for row in rows:
                if row["target_s"] is not None:
                    print(format_target(row))
            print(f"load average {os.getloadavg()[0]:.2f} at the end")
    if args.json:
        Path(args.json).write_text(json.dumps({"before": before, "repeats": args.repeats, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
