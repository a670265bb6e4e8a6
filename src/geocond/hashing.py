"""SHA-256 of files: what binds a manifest to its demos, a checkpoint to its run and a policy to its host."""

from __future__ import annotations

import hashlib
from pathlib import Path


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while True:
            b = f.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def sha256_tree(root: str | Path, files: list[Path] | None = None) -> str:
    """One SHA-256 over ``files`` (default: every file below ``root``), sorted by their names
    relative to ``root``: each name, then its bytes."""
    root = Path(root)
    h = hashlib.sha256()
    for p in sorted(files if files is not None else (q for q in root.rglob("*") if q.is_file())):
        h.update(str(p.relative_to(root)).encode())
        with open(p, "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()
