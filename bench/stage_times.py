"""Where the time of a workflow run goes: sums Snakemake's per-job benchmark files by stage.

    python bench/stage_times.py results/benchmarks [--wall SECONDS]

Each heavy rule writes ``results/benchmarks/<stage>/<job>.tsv`` (wall seconds ``s``, ``cpu_time``,
``max_rss``). This prints, per stage, the number of jobs, their summed and mean wall time, the
largest resident memory, and each stage's share of the summed job time. With ``--wall`` (the
run's elapsed time) it also prints how well the jobs filled the cores (summed job time / wall).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd


def stage_of(path: Path, root: Path) -> str:
    from geocond.policies import STATE_POLICIES

    rel = path.relative_to(root)
    parts = list(rel.parts[:-1])
    name = rel.stem
    # data/demos_task0.tsv -> data/demos; eval/main/c0_seed0_task0 -> eval/main;
    # train/state-rel_seed0 -> train/frame (the frame diagnostic's state-only policies)
    if parts and parts[0] == "data":
        parts.append(name.split("_")[0])
    if parts == ["train"] and name.rsplit("_seed", 1)[0] in STATE_POLICIES:
        parts.append("frame")
    return "/".join(parts) or name


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("root", type=Path)
    ap.add_argument("--wall", type=float, default=None, help="elapsed seconds of the whole run")
    args = ap.parse_args()
    rows = []
    for tsv in sorted(args.root.rglob("*.tsv")):
        df = pd.read_csv(tsv, sep="\t")
        rows.append({"stage": stage_of(tsv, args.root), "s": float(df["s"].iloc[-1]),
                     "cpu_s": float(df["cpu_time"].iloc[-1]), "max_rss_mb": float(df["max_rss"].iloc[-1])})
    if not rows:
        raise SystemExit(f"{args.root}: no benchmark files")
    df = pd.DataFrame(rows)
    total = df["s"].sum()
    table = df.groupby("stage").agg(jobs=("s", "size"), sum_s=("s", "sum"), mean_s=("s", "mean"),
                                    cpu_s=("cpu_s", "sum"), max_rss_mb=("max_rss_mb", "max"))
    table["share"] = table["sum_s"] / total
    print(table.sort_values("sum_s", ascending=False).to_string(float_format=lambda v: f"{v:.2f}"))
    print(f"\nsummed job time {total:.0f} s over {len(df)} jobs")
    if args.wall:
        print(f"elapsed {args.wall:.0f} s; summed job time / elapsed = {total / args.wall:.2f} (2 cores: at most 2)")


if __name__ == "__main__":
    main()
