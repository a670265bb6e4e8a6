# Helpers shared by the rules: paths, wildcard constraints and config lookups. No study logic.
from pathlib import Path

RESULTS = "results"


wildcard_constraints:
    condition="|".join(["c0", "c1", "c2", "f0", "f0-shuffled", "b1"]),
    seed=r"\d+",
    task=r"\d+",


def supplied_records_dir():
    return config["analysis"]["records_dir"]


def analysis_record_files():
    """The .jsonl files the analysis reads: a supplied folder, or what the workflow produced."""
    folder = supplied_records_dir()
    if folder is not None:
        files = sorted(str(p) for p in Path(folder).rglob("*.jsonl"))
        if not files:
            raise ValueError(
                f"config analysis.records_dir: no .jsonl files under {folder!r} "
                "(expected a folder of episode records)"
            )
        return files
    raise ValueError(
        "config analysis.records_dir is null and this workflow has no evaluation rules yet: "
        "set it to a folder of episode records"
    )


def contrast_args():
    return " ".join(f"--contrast {a} {b}" for a, b in config["analysis"]["contrasts"])


def all_targets():
    return [f"{RESULTS}/analysis/summary.json"]
