# Helpers shared by the rules: paths, wildcard constraints and config lookups. No study logic:
# every rule calls one geocond command, and these only say which files and settings it gets.
import json
from pathlib import Path

RESULTS = "results"
CONDITIONS = ["c0", "c1", "c2", "f0", "f0-shuffled", "b1"]


wildcard_constraints:
    condition="|".join(c.replace("-", r"\-") for c in CONDITIONS),
    seed=r"\d+",
    task=r"\d+",
    policy=r"state-abs|state-rel|state-abs-mlp",


def analysis_only():
    """True when the config points the analysis at supplied records: nothing else runs."""
    return config["analysis"]["records_dir"] is not None


def as_json(value):
    """A config value as one shell-safe JSON word (params: track it; the command parses it)."""
    text = json.dumps(value, sort_keys=True, separators=(",", ":"))
    if "'" in text:
        raise ValueError(f"config value {text}: single quotes are not supported in settings")
    return f"'{text}'"


# ---- data -------------------------------------------------------------------------------------
def official_demo_files():
    folder = config["data"]["official_dir"]
    if folder is None:
        raise ValueError("config data.official_dir: null, but data.source is 'official' (expected a folder of LIBERO-Spatial *.hdf5 files)")
    files = sorted(str(p) for p in Path(folder).glob("*.hdf5"))
    if not files:
        raise ValueError(f"config data.official_dir: no .hdf5 files in {folder!r}")
    return files


def demo_files():
    if config["data"]["source"] == "official":
        return official_demo_files()
    return expand(f"{RESULTS}/data/demos/task{{task}}.hdf5", task=config["study"]["tasks"])


MANIFEST = f"{RESULTS}/data/manifest.json"
VERIFIED = f"{RESULTS}/data/manifest.verified"


def cache_file(task):
    return f"{RESULTS}/data/cache/task{task}.h5"


def vision_file(task):
    return f"{RESULTS}/data/vision/task{task}.h5"


# ---- training ---------------------------------------------------------------------------------
def train_settings(condition):
    """The backbone/policy/train settings of one condition: shared sections + its overrides."""
    overrides = config["condition_overrides"].get(condition, {})
    return {
        "backbone": config["backbone"],
        "policy": {**config["policy"], **overrides.get("policy", {})},
        "train": {**config["train"], **overrides.get("train", {}), "device": config["device"]},
    }


def train_dir(condition, seed):
    return f"{RESULTS}/train/{condition}/seed{seed}"


def eval_settings():
    return {"backbone": config["backbone"], "sim": config["sim"]}


# ---- targets ----------------------------------------------------------------------------------
def main_records():
    s = config["study"]
    return expand(
        f"{RESULTS}/eval/main/{{condition}}/seed{{seed}}/task{{task}}.jsonl",
        condition=s["conditions"], seed=s["seeds"], task=s["tasks"],
    )


def layout_records():
    c = config["layout"]
    return expand(
        f"{RESULTS}/eval/layout/{{condition}}/seed{c['seed']}/task{{task}}.jsonl",
        condition=c["conditions"], task=c["tasks"],
    )


def knockout_records():
    c = config["knockout"]
    return expand(
        f"{RESULTS}/eval/knockout/{{condition}}/seed{{seed}}/task{{task}}.jsonl",
        condition=c["conditions"], seed=c["seeds"], task=config["study"]["tasks"],
    )


def frame_records():
    return expand(f"{RESULTS}/eval/frame/{{policy}}.jsonl", policy=config["frame"]["policies"])


def training_curves():
    s = config["study"]
    return expand(f"{RESULTS}/train/{{condition}}/seed{{seed}}/curve.tsv", condition=s["conditions"], seed=s["seeds"])


def analysis_record_files():
    """The .jsonl files the analysis reads: a supplied folder, or what the workflow produces."""
    folder = config["analysis"]["records_dir"]
    if folder is not None:
        files = sorted(str(p) for p in Path(folder).rglob("*.jsonl"))
        if not files:
            raise ValueError(
                f"config analysis.records_dir: no .jsonl files under {folder!r} (expected a folder of episode records)"
            )
        return files
    return main_records() + layout_records() + knockout_records() + frame_records()


def contrast_args():
    return " ".join(f"--contrast {a} {b}" for a, b in config["analysis"]["contrasts"])


def all_targets():
    targets = [f"{RESULTS}/analysis/summary.json"]
    if not analysis_only():
        targets += training_curves()
    return targets
