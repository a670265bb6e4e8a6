"""What the main matrix's shared job saves: one policy's main and fit cells as two jobs (an older layout
of the workflow) and as one ``evaluate_main``-style job, timed in the same run.

    python bench/bench_shared_job.py --results results --policy c0 --seed 0 --out /tmp/shared-bench

It reads a finished run's ``results/`` (the manifest and the saved policy ``train/<policy>/seed<S>``),
runs ``geocond evaluate`` as the workflow does (every held-out state, and ``--fit-states`` own
training states, on each of ``--tasks``: one job over all of them, as the workflow's per-policy
jobs did), alternating the two ways ``--rounds`` times, and writes only under ``--out``. It prints
each way's wall time per round, their ratio, and whether the two ways' cells are identical: every
record line byte for byte but its ``wall_s``, every trajectory array exactly (:func:`compare_cells`,
also used by ``bench/bench_cell_jobs.py``). ``--configfile`` overlays the config the policies were
trained with (e.g. ``config/smoke.yaml``), as Snakemake merges it. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "config" / "config.yaml"


def add_job_options(ap: argparse.ArgumentParser) -> None:
    """The options both benches share: which results, policy, cells and config."""
    ap.add_argument("--results", type=Path, required=True, help="a finished run's results/ folder")
    ap.add_argument("--policy", default="c0")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 4, 8])
    ap.add_argument("--fit-states", default="1", help="own training states per task (the default's fit.n_states)")
    ap.add_argument("--configfile", type=Path, nargs="*", default=[],
                    help="config files merged over config/config.yaml, in order (those the run was made with)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True, help="folder for the records (created; must be empty)")


def check_out(out: Path) -> None:
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"--out {out}: not empty; expected a new or empty folder")


def eval_settings(configfiles) -> str:
    """The evaluation jobs' --settings (backbone and sim), from config.yaml and the overlays."""
    import yaml
    from snakemake.utils import update_config

    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    for path in configfiles:
        update_config(config, yaml.safe_load(Path(path).read_text()) or {})
    return json.dumps({"backbone": config["backbone"], "sim": config["sim"]})


def evaluate_command(args, experiments: list[str], episodes: list[str], tasks, outs: list[Path]) -> list[str]:
    """One ``geocond evaluate`` job as the workflow's rules write it, on the CPU with one thread."""
    return ["geocond", "evaluate", "--experiment", *experiments,
            "--policy", str(args.results / "train" / args.policy / f"seed{args.seed}" / "policy"),
            "--manifest", str(args.results / "data" / "manifest.json"), "--task", *map(str, tasks),
            "--seed", str(args.seed), "--episodes", *episodes, "--settings", eval_settings(args.configfile),
            "--device", "cpu", "--threads", "1", "--out", *map(str, outs)]


def run_timed(cmd: list[str]) -> float:
    """Run one job (its output discarded unless it fails); its wall seconds."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:4])} ... failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t0


def evaluate(args, experiments: list[str], episodes: list[str], outs: list[Path], tasks=None) -> float:
    """One ``geocond evaluate`` job over ``tasks`` (default: all of ``--tasks``), timed."""
    return run_timed(evaluate_command(args, experiments, episodes, args.tasks if tasks is None else tasks, outs))


def cells(folder: Path, experiment: str, tasks) -> list[Path]:
    return [folder / experiment / f"task{t}.jsonl" for t in tasks]


def _record_lines(folder: Path) -> dict[str, list[str]]:
    """Every cell's record lines as written, with only the wall time cut out, by relative path."""
    wall = re.compile(r'"wall_s": [^,}]+')
    return {str(p.relative_to(folder)): [wall.sub('"wall_s": null', line) for line in p.read_text().splitlines()]
            for p in sorted(folder.rglob("*.jsonl"))}


def compare_cells(a: Path, b: Path) -> tuple[int, list[str]]:
    """The records under ``a`` and ``b`` (the same cells' files at the same relative paths): how many
    records ``a`` holds, and every difference: a file on one side only, a record line that differs
    in any byte but its ``wall_s``, a trajectory array that differs in any value."""
    import numpy as np

    from geocond.evaluate.trajectory_files import read_trajectories, trajectory_path

    lines_a, lines_b = _record_lines(a), _record_lines(b)
    problems = [f"only under {a if name in lines_a else b}: {name}" for name in sorted(set(lines_a) ^ set(lines_b))]
    for name in sorted(set(lines_a) & set(lines_b)):
        if lines_a[name] != lines_b[name]:
            problems.append(f"{name}: record lines differ")
        ta, tb = read_trajectories(trajectory_path(a / name)), read_trajectories(trajectory_path(b / name))
        if ta.keys() != tb.keys() or any(not np.array_equal(x, tb[key].arrays()[field])
                                         for key in ta for field, x in ta[key].arrays().items()):
            problems.append(f"{name}: trajectories differ")
    return sum(map(len, lines_a.values())), problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_job_options(ap)
    args = ap.parse_args(argv)
    check_out(args.out)
    separate, shared = [], []
    for r in range(args.rounds):
        two, one = args.out / f"round{r}" / "separate", args.out / f"round{r}" / "shared"
        separate.append(evaluate(args, ["main"], ["all"], cells(two, "main", args.tasks))
                        + evaluate(args, ["fit"], [args.fit_states], cells(two, "fit", args.tasks)))
        shared.append(evaluate(args, ["main", "fit"], ["all", args.fit_states],
                               cells(one, "main", args.tasks) + cells(one, "fit", args.tasks)))
        print(f"round {r}: main and fit as two jobs {separate[-1]:.1f} s, as one job {shared[-1]:.1f} s", flush=True)
    n, problems = compare_cells(args.out / "round0" / "separate", args.out / "round0" / "shared")
    print(f"{args.policy} seed {args.seed}, tasks {args.tasks}: two jobs / one job = "
          f"{statistics.median(separate) / statistics.median(shared):.2f} (medians over {args.rounds} round(s); "
          f"{statistics.median(separate) - statistics.median(shared):.1f} s saved per policy); "
          f"records {'identical' if not problems else 'DIFFERENT'} ({n} episodes)")
    for p in problems:
        print("  " + p)
    return 0 if not problems else 1


if __name__ == "__main__":
    raise SystemExit(main())
