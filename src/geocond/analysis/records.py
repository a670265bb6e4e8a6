"""Loading and validating episode records (DESIGN.md "Episode record").

One JSON object per line; blank lines are skipped; extra fields are allowed and ignored
(except ``error``, whose presence is counted). Every problem raises
:class:`geocond.errors.InputError` naming the file and line (or both lines for a duplicate).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

from geocond.errors import InputError

EXPERIMENTS = ("main", "frame", "layout", "knockout")
STAGES = ("reach", "grasp", "transport", "place")
BOOL_FIELDS = ("success",) + STAGES
INT_FIELDS = ("seed", "task", "episode")
# Field that joins the key of each experiment, beyond (condition, seed, task, episode).
EXTRA_KEY_FIELD = {"main": None, "frame": "angle_deg", "layout": "shift_cm", "knockout": "knockout"}

Number = int | float


@dataclass(frozen=True, slots=True)
class Record:
    """One validated rollout. ``level`` is angle_deg / shift_cm / knockout mode, else None."""

    experiment: str
    condition: str
    seed: int
    task: int
    episode: int
    success: bool
    reach: bool
    grasp: bool
    transport: bool
    place: bool
    min_ee_obj_dist: float
    level: Number | str | None
    errored: bool
    source: str  # "file:line"

    @property
    def pair_key(self) -> tuple[int, int, int]:
        """(seed, task, episode): the key paired across conditions."""
        return (self.seed, self.task, self.episode)

    @property
    def key(self) -> tuple:
        """The record's unique key within its experiment."""
        return (self.experiment, self.condition, self.seed, self.task, self.episode, self.level)

    def stage(self, name: str) -> bool:
        return bool(getattr(self, name))


def normalize_number(value: Number) -> Number:
    """Integral floats become ints (45.0 -> 45), so 45 and 45.0 are one key."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def key_str(value: Number | str) -> str:
    """Summary-JSON key of a seed/task/angle/shift: "45", "2.5"."""
    if isinstance(value, str):
        return value
    value = normalize_number(value)
    return str(value) if isinstance(value, int) else repr(float(value))


def _type_name(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    return "object"


def parse_record(obj: object, where: str) -> Record:
    """Validate one decoded JSON value; ``where`` is "file:line" for messages."""
    if not isinstance(obj, dict):
        raise InputError(f"{where}: expected a JSON object, got {_type_name(obj)}")

    def need(name: str, ok, expected: str):
        if name not in obj:
            raise InputError(f"{where}: missing field '{name}' ({expected})")
        value = obj[name]
        if not ok(value):
            raise InputError(
                f"{where}: field '{name}' must be {expected}, got {_type_name(value)}"
                + ("" if value is None else f" {json.dumps(value)}")
            )
        return value

    def is_int(v):
        return isinstance(v, int) and not isinstance(v, bool)

    def is_number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    experiment = need("experiment", lambda v: isinstance(v, str), "a string")
    if experiment not in EXPERIMENTS:
        raise InputError(
            f"{where}: unknown experiment {experiment!r} (expected one of {', '.join(EXPERIMENTS)})"
        )
    condition = need("condition", lambda v: isinstance(v, str) and v != "", "a non-empty string")
    ints = {f: need(f, is_int, "an integer") for f in INT_FIELDS}
    bools = {f: need(f, lambda v: isinstance(v, bool), "a boolean (true/false)") for f in BOOL_FIELDS}
    dist = need("min_ee_obj_dist", is_number, "a finite number (metres)")
    level_field = EXTRA_KEY_FIELD[experiment]
    level: Number | str | None = None
    if level_field == "knockout":
        level = need("knockout", lambda v: isinstance(v, str) and v != "",
                     "a non-empty string for knockout records")
    elif level_field is not None:
        level = normalize_number(
            need(level_field, is_number, f"a finite number for {experiment} records")
        )
    error = obj.get("error")
    return Record(
        experiment=experiment, condition=condition, **ints, **bools,
        min_ee_obj_dist=float(dist), level=level,
        errored=error is not None and error is not False and error != "",
        source=where,
    )


def iter_record_files(paths: Iterable[str | Path]) -> list[Path]:
    """``.jsonl`` files named directly, or found recursively (sorted) in named folders."""
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            files.extend(sorted(q for q in p.rglob("*.jsonl") if q.is_file()))
        elif p.is_file():
            files.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    return files


def load_records(paths: Iterable[str | Path]) -> list[Record]:
    """Read and validate every record; reject duplicates (naming both locations)."""
    files = iter_record_files(paths)
    records: list[Record] = []
    seen: dict[tuple, str] = {}
    for f in files:
        try:
            text = f.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(f"{f}: cannot read records: {err}") from err
        for lineno, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            where = f"{f}:{lineno}"
            try:
                obj = json.loads(line)
            except json.JSONDecodeError as err:
                raise InputError(f"{where}: malformed JSON: {err.msg} (column {err.colno})") from err
            rec = parse_record(obj, where)
            if rec.key in seen:
                raise InputError(
                    f"{where}: duplicate episode key {describe_key(rec)}; first seen at {seen[rec.key]}"
                )
            seen[rec.key] = where
            records.append(rec)
    if not records:
        shown = ", ".join(str(p) for p in paths) or "(no paths)"
        raise InputError(f"{shown}: no episode records found (.jsonl files, one JSON object per line)")
    return records


def describe_key(rec: Record) -> str:
    parts = [f"experiment={rec.experiment}", f"condition={rec.condition}", f"seed={rec.seed}",
             f"task={rec.task}", f"episode={rec.episode}"]
    field = EXTRA_KEY_FIELD[rec.experiment]
    if field is not None:
        parts.append(f"{field}={key_str(rec.level)}")
    return "(" + ", ".join(parts) + ")"
