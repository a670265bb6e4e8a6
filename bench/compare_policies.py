"""Compare two runs' saved policies file by file.

    python bench/compare_policies.py BEFORE/results AFTER/results

Every saved policy -- ``train/<name>/seed<S>/policy/``, or, in runs made before the refactor of
issue 8, ``train/<name>/seed<S>/adapter/`` and ``frame/<name>/adapter/`` (seed from its config) --
must hold the same files with the same bytes; peft's ``adapter_config.json`` is
compared as JSON with ``target_modules`` as a set (older runs wrote it in set order).
Exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def saved_seed(folder: Path) -> int:
    for name, key in (("policy_config.json", "policy_config"), ("state_mlp_config.json", "config")):
        if (folder / name).is_file():
            return int(json.loads((folder / name).read_text())[key]["seed"])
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


def normalised_json(path: Path) -> dict:
    meta = json.loads(path.read_text())
    if isinstance(meta.get("target_modules"), list):
        meta["target_modules"] = sorted(meta["target_modules"])
    return meta


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    a, b = saved_policies(args.before), saved_policies(args.after)
    problems = [f"runs only on one side: {sorted(set(a) ^ set(b))}"] if set(a) != set(b) else []
    files = 0
    for run in sorted(set(a) & set(b)):
        names_a = {p.relative_to(a[run]) for p in a[run].rglob("*") if p.is_file()}
        names_b = {p.relative_to(b[run]) for p in b[run].rglob("*") if p.is_file()}
        if names_a != names_b:
            problems.append(f"{run}: files differ: {sorted(map(str, names_a ^ names_b))}")
        for name in sorted(names_a & names_b):
            files += 1
            fa, fb = a[run] / name, b[run] / name
            same = (normalised_json(fa) == normalised_json(fb)) if name.name == "adapter_config.json" \
                else fa.read_bytes() == fb.read_bytes()
            if not same:
                problems.append(f"{run}: {name} differs")
    print(f"{len(a)} saved policies before, {len(b)} after, {files} files compared; {len(problems)} difference(s)")
    for p in problems:
        print("  " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
