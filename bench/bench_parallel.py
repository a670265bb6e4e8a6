"""How well the workflow uses two cores: the same part of the default DAG run with ``-j1`` and with
``-j2``, one after the other, each from scratch in its own copy of the workflow; prints both wall
times and their ratio (the speed-up), and each run's summed job time / wall (from the jobs'
``benchmark:`` files).

    python bench/bench_parallel.py                           # the data and seed 0's six training runs
    python bench/bench_parallel.py --targets all --configfile config/smoke.yaml
    python bench/bench_parallel.py --keep /tmp/par           # keep both copies (logs, benchmarks)

The default part (``--targets`` unset) is everything seed 0's training runs need: the scripted
demonstrations, the manifest and its verification, the frame caches and vision features of the
three tasks, and the six conditions' training runs (18 jobs). Jobs pin one torch thread each
(``train.threads``, ``evaluate.threads``), so ``-j2`` runs two at a time. Run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from fixtures.workflow_copy import copy_workflow  # noqa: E402  (the tests' fresh workflow copy)


def default_targets(seed: int = 0) -> list[str]:
    import yaml

    study = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())["study"]
    return [f"results/train/{c}/seed{seed}/summary.json" for c in study["conditions"]]


def run(workdir: Path, jobs: int, targets: list[str], configfiles: list[str]) -> dict:
    cmd = [sys.executable, "-m", "snakemake", f"-j{jobs}", *targets]
    if configfiles:
        cmd += ["--configfile", *configfiles]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    (workdir / f"snakemake-j{jobs}.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise SystemExit(f"snakemake -j{jobs} failed (rc {proc.returncode}); see {workdir}/snakemake-j{jobs}.log")
    tsvs = sorted((workdir / "results" / "benchmarks").rglob("*.tsv"))
    summed = sum(float(pd.read_csv(p, sep="\t")["s"].iloc[0]) for p in tsvs)
    return {"jobs": jobs, "wall_s": wall, "benchmarked_jobs": len(tsvs), "summed_job_s": summed,
            "summed_over_wall": summed / wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--targets", nargs="+", default=None, help="snakemake targets (default: see above)")
    ap.add_argument("--configfile", nargs="+", default=[], help="merged over config/config.yaml")
    ap.add_argument("--keep", default=None, help="keep both workflow copies under this folder")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    targets = args.targets or default_targets()
    parent = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-parallel-"))
    try:
        results = []
        for jobs in (1, 2):  # one after the other: never both at once
            workdir = copy_workflow(parent / f"j{jobs}")
            results.append(run(workdir, jobs, targets, args.configfile))
    finally:
        if not args.keep:
            shutil.rmtree(parent, ignore_errors=True)
    one, two = results
    print(f"targets: {' '.join(targets)}{' with ' + ' '.join(args.configfile) if args.configfile else ''}")
    print(f"{'':4s} {'wall s':>8s} {'jobs':>5s} {'summed job s':>13s} {'summed/wall':>12s}")
    for r in results:
        print(f"-j{r['jobs']:<2d} {r['wall_s']:8.1f} {r['benchmarked_jobs']:5d} {r['summed_job_s']:13.1f} "
              f"{r['summed_over_wall']:12.2f}")
    speedup = one["wall_s"] / two["wall_s"]
    print(f"speed-up -j2 over -j1: {speedup:.2f}x")
    if args.json:
        Path(args.json).write_text(json.dumps({"targets": targets, "runs": results, "speedup": speedup}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
