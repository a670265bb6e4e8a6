"""Per-cell evaluation jobs against one per-policy job, on the same cells, timed in one run.

    python bench/bench_cell_jobs.py --results results --policy c0 --seed 0 --tasks 0 4 8 --out /tmp/cell-bench

The workflow runs one ``evaluate_main`` job per (condition, seed, task): the task's main cell and
its fit cell; the alternative is one job rolling a policy out on every task. On a finished run's ``results/``
(the manifest and the saved policy), each round runs the policy's main and fit cells of ``--tasks``

* as one per-policy job (``--task`` every task);
* as one job per task, one at a time (as ``snakemake -j1`` would);
* as one job per task, two at a time (as ``snakemake -j2`` would);

writing only under ``--out`` (the order of the three alternates between rounds). It prints each
way's summed job time and wall time, their ratios to the per-policy job's (one job: its summed
time is its wall time), and whether every way's cells are identical to the per-policy job's:
every record line byte for byte but its ``wall_s``, every trajectory array exactly
(``bench/bench_shared_job.py``'s :func:`compare_cells`). Exits 1 if any differs. ``--configfile``
overlays the config the policies were trained with (e.g. ``config/smoke.yaml``). The ratios mean
something only on a quiet machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_shared_job import add_job_options, cells, check_out, compare_cells, evaluate  # noqa: E402

# Each way: how many jobs run at once (None: one job over every task).
JOBS_AT_ONCE = {"per-policy": None, "per-cell -j1": 1, "per-cell -j2": 2}
WAYS = tuple(JOBS_AT_ONCE)


def run_way(args, way: str, folder: Path) -> tuple[float, float]:
    """One way's (summed job time, wall time) for the policy's main and fit cells of ``--tasks``."""
    experiments, episodes = ["main", "fit"], ["all", args.fit_states]

    def job(tasks) -> float:
        return evaluate(args, experiments, episodes, cells(folder, "main", tasks) + cells(folder, "fit", tasks), tasks)

    t0 = time.perf_counter()
    if JOBS_AT_ONCE[way] is None:
        times = [job(args.tasks)]
    else:
        with ThreadPoolExecutor(max_workers=JOBS_AT_ONCE[way]) as pool:
            times = list(pool.map(job, [[t] for t in args.tasks]))
    return sum(times), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_job_options(ap)
    args = ap.parse_args(argv)
    check_out(args.out)
    summed = {w: [] for w in WAYS}
    wall = {w: [] for w in WAYS}
    problems = []
    for r in range(args.rounds):
        order = WAYS if r % 2 == 0 else WAYS[::-1]
        for way in order:
            s, w = run_way(args, way, args.out / f"round{r}" / way.replace(" ", ""))
            summed[way].append(s)
            wall[way].append(w)
            print(f"round {r}: {way}: summed job time {s:.1f} s, wall {w:.1f} s", flush=True)
        for way in WAYS[1:]:
            n, found = compare_cells(args.out / f"round{r}" / "per-policy", args.out / f"round{r}" / way.replace(" ", ""))
            problems += [f"round {r}, {way}: {p}" for p in found]
    med = {w: (statistics.median(summed[w]), statistics.median(wall[w])) for w in WAYS}
    base_summed, base_wall = med["per-policy"]
    print(f"{args.policy} seed {args.seed}, main and fit cells of tasks {args.tasks} ({n} episodes per way), "
          f"medians over {args.rounds} round(s):")
    for way in WAYS[1:]:
        s, w = med[way]
        print(f"  {way} / per-policy: summed job time {s / base_summed:.2f}, wall {w / base_wall:.2f}")
    print(f"records {'identical' if not problems else 'DIFFERENT'} in every way (all but wall_s, byte for byte; "
          "trajectories exactly)")
    for p in problems:
        print("  " + p)
    return 0 if not problems else 1


if __name__ == "__main__":
    raise SystemExit(main())
