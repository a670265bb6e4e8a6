"""Compare two runs' episode records field by field (all but wall times and paths).

    python bench/compare_records.py BEFORE/results/eval AFTER/results/eval

Records are matched by their key (experiment, condition, seed, task, episode, variant), wherever
their files lie. Ignored: ``wall_s``, ``traceback`` (it names source files and lines) and
``checkpoint_sha256`` (a hash of the saved policy's files: ``bench/compare_policies.py`` compares
those files themselves; older runs wrote peft's ``target_modules`` in per-process set
order, so the hash differed between any two runs).
Numbers compare with ``==`` (so 10 and 10.0 are equal). Exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from geocond.records import parse_record

IGNORED = {"wall_s", "traceback", "checkpoint_sha256"}


def load(folder: Path) -> dict[tuple, dict]:
    out = {}
    for path in sorted(folder.rglob("*.jsonl")):
        for lineno, line in enumerate(path.read_text().splitlines(), 1):
            if line.strip():
                obj = json.loads(line)
                out[parse_record(obj, f"{path}:{lineno}").key] = obj
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    a, b = load(args.before), load(args.after)
    problems = [f"only in {args.before}: {k}" for k in sorted(set(a) - set(b), key=str)]
    problems += [f"only in {args.after}: {k}" for k in sorted(set(b) - set(a), key=str)]
    for key in sorted(set(a) & set(b), key=str):
        fields = (set(a[key]) | set(b[key])) - IGNORED
        for f in sorted(fields):
            if a[key].get(f, "<missing>") != b[key].get(f, "<missing>"):
                problems.append(f"{key} {f}: {a[key].get(f, '<missing>')!r} != {b[key].get(f, '<missing>')!r}")
    print(f"{len(a)} records before, {len(b)} after, {len(set(a) & set(b))} matched; "
          f"{len(problems)} difference(s) (ignoring {', '.join(sorted(IGNORED))})")
    for p in problems[:50]:
        print("  " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
