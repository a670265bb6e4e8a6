"""Compare two runs' saved policies: the same weights, configuration, name and rendering.

    python bench/compare_policies.py BEFORE/results AFTER/results

Every saved policy -- ``train/<name>/seed<S>/policy/``, or, in older runs,
``train/<name>/seed<S>/adapter/`` and ``frame/<name>/adapter/`` (seed from its config) -- is read in either format of its folder:

* the current format: ``config.json`` ({"type", "policy", "config", "backbone", "rendering",
  "trainable_parameters"}) and ``model.safetensors``;
* the older one: ``policy_config.json`` ({"format", "policy_config", "backbone_source",
  "trainable_parameters"}) and ``policy.safetensors``, or for the state MLP ``state_mlp_config.json``
  ({"config", ...}) and ``state_mlp.safetensors``; ``state_policy.json`` naming a state policy
  (otherwise the condition names it); ``rendering.json`` for a policy that sees the cameras;

plus peft's ``lora/`` for the host's policies. Two policies are the same when their registry name,
configuration fields, rendering, backbone source and trainable-parameter count are equal, the
non-LoRA weights (``model.safetensors`` / the old weights file) and ``lora/adapter_model.safetensors``
hold the same tensors (names, dtypes, shapes, bytes), ``lora/adapter_config.json`` is equal as JSON
with ``target_modules`` as a set (older runs wrote it in set order), and every other file (peft's
``lora/README.md``, ...) is on both sides with the same bytes. Prints ``identical``, or each
difference and exits 1.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

NEW_CONFIG, NEW_WEIGHTS = "config.json", "model.safetensors"
OLD_HOST_CONFIG, OLD_HOST_WEIGHTS = "policy_config.json", "policy.safetensors"
OLD_MLP_CONFIG, OLD_MLP_WEIGHTS = "state_mlp_config.json", "state_mlp.safetensors"
OLD_STATE_POLICY, OLD_RENDERING = "state_policy.json", "rendering.json"
FORMAT_FILES = {NEW_CONFIG, NEW_WEIGHTS, OLD_HOST_CONFIG, OLD_HOST_WEIGHTS, OLD_MLP_CONFIG, OLD_MLP_WEIGHTS,
                OLD_STATE_POLICY, OLD_RENDERING}
LORA_WEIGHTS, LORA_CONFIG = "lora/adapter_model.safetensors", "lora/adapter_config.json"


@dataclass
class SavedPolicy:
    """What a saved policy folder holds, in either format (module docstring)."""

    fields: dict  # policy, config, rendering, backbone source, trainable parameters
    weights: Path  # the non-LoRA trainable tensors
    other_files: list[str]  # relative to the folder: lora/... and anything else

    @classmethod
    def read(cls, folder: Path) -> "SavedPolicy":
        other = sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                       if p.is_file() and str(p.relative_to(folder)) not in FORMAT_FILES)
        if (folder / NEW_CONFIG).is_file():
            meta = read_json(folder / NEW_CONFIG)
            backbone = meta["backbone"]
            fields = {"policy": meta["policy"], "config": meta["config"], "rendering": meta["rendering"],
                      "backbone source": None if backbone is None else backbone["source"],
                      "trainable parameters": meta["trainable_parameters"]}
            return cls(fields, folder / NEW_WEIGHTS, other)
        if (folder / OLD_HOST_CONFIG).is_file():
            meta = read_json(folder / OLD_HOST_CONFIG)
            config, backbone, weights = meta["policy_config"], meta["backbone_source"], folder / OLD_HOST_WEIGHTS
        elif (folder / OLD_MLP_CONFIG).is_file():
            meta = read_json(folder / OLD_MLP_CONFIG)
            config, backbone, weights = meta["config"], None, folder / OLD_MLP_WEIGHTS
        else:
            raise ValueError(f"{folder}: none of {NEW_CONFIG}, {OLD_HOST_CONFIG}, {OLD_MLP_CONFIG}")
        marker, rendering = folder / OLD_STATE_POLICY, folder / OLD_RENDERING
        fields = {"policy": read_json(marker)["policy"] if marker.is_file() else config["condition"],
                  "config": config, "rendering": read_json(rendering) if rendering.is_file() else None,
                  "backbone source": backbone, "trainable parameters": meta["trainable_parameters"]}
        return cls(fields, weights, other)


def read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: {err}") from None


def tensors(path: Path) -> dict[str, tuple]:
    """A safetensors file's tensors by name: (dtype, shape, bytes); its ``__metadata__`` left out."""
    data = path.read_bytes()
    size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + size])
    header.pop("__metadata__", None)
    start = 8 + size
    return {name: (h["dtype"], tuple(h["shape"]), data[start + h["data_offsets"][0]:start + h["data_offsets"][1]])
            for name, h in header.items()}


def tensor_differences(a: Path, b: Path, what: str) -> list[str]:
    missing = [side for side, path in (("before", a), ("after", b)) if not path.is_file()]
    if missing:
        return [f"{what}: missing {' and '.join(missing)}"]
    ta, tb = tensors(a), tensors(b)
    problems = [f"{what}: tensors only on one side: {sorted(set(ta) ^ set(tb))}"] if set(ta) != set(tb) else []
    problems += [f"{what}: tensor {name} differs" for name in sorted(set(ta) & set(tb)) if ta[name] != tb[name]]
    return problems


def normalised_adapter_config(path: Path) -> dict:
    meta = read_json(path)
    if isinstance(meta.get("target_modules"), list):
        meta["target_modules"] = sorted(meta["target_modules"])
    return meta


def policy_differences(a_folder: Path, b_folder: Path) -> list[str]:
    a, b = SavedPolicy.read(a_folder), SavedPolicy.read(b_folder)
    problems = [f"{key}: {a.fields[key]!r} != {b.fields[key]!r}" for key in a.fields if a.fields[key] != b.fields[key]]
    problems += tensor_differences(a.weights, b.weights, "weights")
    if set(a.other_files) != set(b.other_files):
        problems.append(f"files only on one side: {sorted(set(a.other_files) ^ set(b.other_files))}")
    for name in sorted(set(a.other_files) & set(b.other_files)):
        fa, fb = a_folder / name, b_folder / name
        if name == LORA_WEIGHTS:
            problems += tensor_differences(fa, fb, name)
        elif name == LORA_CONFIG:
            if normalised_adapter_config(fa) != normalised_adapter_config(fb):
                problems.append(f"{name} differs")
        elif fa.read_bytes() != fb.read_bytes():
            problems.append(f"{name} differs")
    return problems


def saved_seed(folder: Path) -> int:
    for name, key in ((NEW_CONFIG, "config"), (OLD_HOST_CONFIG, "policy_config"), (OLD_MLP_CONFIG, "config")):
        if (folder / name).is_file():
            return int(read_json(folder / name)[key]["seed"])
    raise SystemExit(f"{folder}: no saved config")


def saved_policies(root: Path) -> dict[str, Path]:
    out = {}
    for run in sorted(p for p in root.glob("train/*/seed*") if p.is_dir()):
        folder = run / "policy" if (run / "policy").is_dir() else run / "adapter"
        if folder.is_dir():
            out[f"{run.parent.name}/{run.name}"] = folder
    for folder in sorted(root.glob("frame/*/adapter")):
        out[f"{folder.parent.name}/seed{saved_seed(folder)}"] = folder
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    a, b = saved_policies(args.before), saved_policies(args.after)
    problems = [f"runs only on one side: {sorted(set(a) ^ set(b))}"] if set(a) != set(b) else []
    for run in sorted(set(a) & set(b)):
        try:
            problems += [f"{run}: {p}" for p in policy_differences(a[run], b[run])]
        except (ValueError, KeyError, TypeError) as err:
            problems.append(f"{run}: unreadable ({type(err).__name__}: {err})")
    print(f"{len(a)} saved policies before, {len(b)} after, {len(set(a) & set(b))} compared; "
          f"{len(problems)} difference(s)")
    for p in problems:
        print("  " + p)
    if not problems:
        print("identical")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
