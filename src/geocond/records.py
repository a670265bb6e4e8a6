"""The episode record: one closed-loop rollout, as the rollouts write it and the analysis reads it.

One JSON object per line (``.jsonl``). :class:`EpisodeRecord` owns the fields:

* identity -- ``experiment`` (:data:`geocond.experiments.EXPERIMENTS`), ``condition`` (the policy's
  registry name: a condition, or a state policy of the frame diagnostic), ``seed``, ``task``,
  ``episode`` (the initial-state id) and the experiment's variant field (``angle_deg``,
  ``shift_cm`` or ``knockout``), the *level*;
* outcome -- ``success``, the stages :data:`STAGES`, ``min_ee_obj_dist`` (m), ``steps``, ``error``
  (the episode's exception text, or null) and ``wall_s``;
* provenance and details -- ``checkpoint_sha256``, ``init_states_from``, ``displacement``,
  ``traceback``: written when known, kept but not interpreted when read.

Reading validates every field; blank lines are skipped; extra fields are kept in ``extra``. Every
problem raises :class:`geocond.errors.InputError` naming the file and line (or both lines for a
duplicate key).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from geocond.errors import InputError
from geocond.experiments import EXPERIMENTS, normalize_number

STAGES = ("reach", "grasp", "transport", "place")
BOOL_FIELDS = ("success",) + STAGES
INT_FIELDS = ("seed", "task", "episode")
# What identifies a rollout within a cell: the experiment, seed, episode and the variant fields.
IDENTITY_FIELDS = ("experiment", "seed", "episode") + tuple(
    e.variant_field for e in EXPERIMENTS.values() if e.variant_field is not None
)

Number = int | float


@dataclass(frozen=True)
class EpisodeRecord:
    """One rollout. ``level`` is the experiment's variant value (angle_deg / shift_cm / knockout)."""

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
    min_ee_obj_dist: float | None
    level: Number | str | None = None
    steps: int = 0
    error: str | None = None
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict, compare=False)
    source: str = field(default="", compare=False)  # "file:line" of a record read from disk

    @property
    def variant_field(self) -> str | None:
        return EXPERIMENTS[self.experiment].variant_field

    @property
    def errored(self) -> bool:
        return self.error is not None and self.error is not False and self.error != ""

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

    def to_json(self) -> dict[str, Any]:
        """The JSON object of one line (provenance first, outcome last)."""
        prov = {k: v for k, v in self.extra.items() if k in ("checkpoint_sha256", "init_states_from")}
        details = {k: v for k, v in self.extra.items() if k not in prov}
        out: dict[str, Any] = {"condition": self.condition, "task": self.task, **prov,
                               "experiment": self.experiment, "seed": self.seed, "episode": self.episode}
        if self.variant_field is not None:
            out[self.variant_field] = self.level
        out.update(steps=self.steps, error=self.error, **details)
        out.update({f: getattr(self, f) for f in BOOL_FIELDS})
        out.update(min_ee_obj_dist=self.min_ee_obj_dist, wall_s=self.wall_s)
        return out

    def to_line(self) -> str:
        return json.dumps(self.to_json()) + "\n"


def identity_key(fields: dict) -> tuple:
    """The within-cell identity of a record's or an episode's fields (unset ones are None)."""
    return tuple(fields.get(f) for f in IDENTITY_FIELDS)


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


def parse_record(obj: object, where: str, strict: bool = True) -> EpisodeRecord:
    """Validate one decoded JSON value; ``where`` is "file:line" for messages. ``strict=False``
    also accepts a null ``min_ee_obj_dist`` (an episode that errored before its first observation,
    as a rollout writes it; the analysis needs a number)."""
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
    dist = need("min_ee_obj_dist", is_number if strict else (lambda v: v is None or is_number(v)),
                "a finite number (metres)")
    exp = EXPERIMENTS[experiment]
    level_field = exp.variant_field
    level: Number | str | None = None
    if exp.variant_kind == "string":
        level = need(level_field, lambda v: isinstance(v, str) and v != "",
                     f"a non-empty string for {experiment} records")
    elif level_field is not None:
        level = normalize_number(
            need(level_field, is_number, f"a finite number for {experiment} records")
        )
    known = {"experiment", "condition", "error", "min_ee_obj_dist", "steps", "wall_s", level_field,
             *INT_FIELDS, *BOOL_FIELDS}
    return EpisodeRecord(
        experiment=experiment, condition=condition, **ints, **bools,
        min_ee_obj_dist=None if dist is None else float(dist), level=level, steps=obj.get("steps", 0), error=obj.get("error"),
        wall_s=obj.get("wall_s", 0.0), extra={k: v for k, v in obj.items() if k not in known}, source=where,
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


def load_records(paths: Iterable[str | Path]) -> list[EpisodeRecord]:
    """Read and validate every record; reject duplicates (naming both locations)."""
    files = iter_record_files(paths)
    records: list[EpisodeRecord] = []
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


def describe_key(rec: EpisodeRecord) -> str:
    parts = [f"experiment={rec.experiment}", f"condition={rec.condition}", f"seed={rec.seed}",
             f"task={rec.task}", f"episode={rec.episode}"]
    if rec.variant_field is not None:
        parts.append(f"{rec.variant_field}={key_str(rec.level)}")
    return "(" + ", ".join(parts) + ")"
