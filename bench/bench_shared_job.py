"""What the main matrix's shared job saves: one policy's main and fit cells as two jobs (the workflow
before issue 22's last stop) and as the one ``evaluate_main`` job, timed in the same run.

    python bench/bench_shared_job.py --results results --policy c0 --seed 0 --out /tmp/shared-bench

It reads a finished run's ``results/`` (the manifest and the saved policy ``train/<policy>/seed<S>``),
runs ``geocond evaluate`` as the workflow does (every study task, every held-out state, and
``--fit-states`` own training states), alternating the two ways ``--rounds`` times, and writes
only under ``--out``. It prints each way's wall time per round, their ratio, and whether the two
ways' records agree (``bench/compare_records.py``'s comparison). Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "config.yaml"


def evaluate(args, experiments: list[str], episodes: list[str], outs: list[Path]) -> float:
    """One ``geocond evaluate`` job with the default config's backbone and sim settings, timed."""
    import yaml

    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    settings = json.dumps({"backbone": config["backbone"], "sim": config["sim"]})
    cmd = ["geocond", "evaluate", "--experiment", *experiments,
           "--policy", str(args.results / "train" / args.policy / f"seed{args.seed}" / "policy"),
           "--manifest", str(args.results / "data" / "manifest.json"), "--task", *map(str, args.tasks),
           "--seed", str(args.seed), "--episodes", *episodes, "--settings", settings, "--device", "cpu",
           "--threads", "1", "--out", *map(str, outs)]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def cells(folder: Path, experiment: str, tasks) -> list[Path]:
    return [folder / experiment / f"task{t}.jsonl" for t in tasks]


def main(argv=None) -> int:
    from compare_records import IGNORED, load

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", type=Path, required=True)
    ap.add_argument("--policy", default="c0")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", type=int, nargs="+", default=[0, 4, 8])
    ap.add_argument("--fit-states", default="1", help="own training states per task (the default's fit.n_states)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True, help="folder for the records (created; must be empty)")
    args = ap.parse_args(argv)
    if args.out.exists() and any(args.out.iterdir()):
        raise SystemExit(f"--out {args.out}: not empty; expected a new or empty folder")
    separate, shared = [], []
    for r in range(args.rounds):
        two, one = args.out / f"round{r}" / "separate", args.out / f"round{r}" / "shared"
        separate.append(evaluate(args, ["main"], ["all"], cells(two, "main", args.tasks))
                        + evaluate(args, ["fit"], [args.fit_states], cells(two, "fit", args.tasks)))
        shared.append(evaluate(args, ["main", "fit"], ["all", args.fit_states],
                               cells(one, "main", args.tasks) + cells(one, "fit", args.tasks)))
        print(f"round {r}: main and fit as two jobs {separate[-1]:.1f} s, as one job {shared[-1]:.1f} s", flush=True)
    a, b = load(args.out / "round0" / "separate"), load(args.out / "round0" / "shared")
    same = a.keys() == b.keys() and all({k: v for k, v in a[key].items() if k not in IGNORED}
                                        == {k: v for k, v in b[key].items() if k not in IGNORED} for key in a)
    print(f"{args.policy} seed {args.seed}, tasks {args.tasks}: two jobs / one job = "
          f"{statistics.median(separate) / statistics.median(shared):.2f} (medians over {args.rounds} round(s); "
          f"{statistics.median(separate) - statistics.median(shared):.1f} s saved per policy); "
          f"records {'identical' if same else 'DIFFERENT'} ({len(a)} episodes)")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
