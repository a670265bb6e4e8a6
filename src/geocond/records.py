"""The episode record: one closed-loop rollout, as the rollouts write it and the analysis reads it.

One JSON object per line (``.jsonl``). :class:`EpisodeRecord` owns the fields:

* key -- ``experiment`` (:data:`geocond.experiments.EXPERIMENTS`), ``condition`` (the policy's
  registry name: a condition, or a state policy of the frame diagnostic), ``seed``, ``task``,
  ``episode`` (the initial-state id; for the experiments that start from training demonstrations,
  fit and frame, the demonstration's index) and the experiment's variant field (``angle_deg``,
  ``shift_cm`` or ``knockout``), the *level* (:data:`KEY_FIELDS`);
* outcome -- ``success``, the stages :data:`STAGES`, ``min_ee_obj_dist`` (m), ``steps``, ``error``
  (the episode's exception text, or null) and ``wall_s``;
* provenance and details -- ``checkpoint_sha256``, ``init_states_from``, ``eval_settings`` (the
  sim and backbone settings the rollout ran with), ``displacement``, ``traceback``: written when
  known, kept but not interpreted when read.

The outcome's contract (what the rollouts guarantee, and reading rejects as impossible):

* ``place`` is the task's success predicate, so ``place == success``; stages are cumulative
  (place => transport => grasp => reach, :mod:`geocond.stages`); a success has no ``error``;
* ``min_ee_obj_dist`` is >= 0, or null when the episode ended before its first observation
  (the simulator failed at reset): such an episode has an ``error`` and reached no stage. The
  analysis counts it as a failure and leaves it out of the mean distances;
* a ``displacement`` (the layout diagnostic's, :meth:`geocond.sim.displace.Displacement.to_dict`)
  has a boolean ``valid``; a placement that could not be made (``valid: false``) is a failure with
  its ``error`` (the rollout starts no episode from it), and the analysis leaves it out of n.

The key (:data:`KEY_FIELDS`, :attr:`EpisodeRecord.key_fields`) is the one notion every other
derives from: a cell (one policy on one task) fixes :data:`CELL_FIELDS`, and within it a rollout is
named by the rest, its identity (:data:`IDENTITY_FIELDS`: what a rerun reuses, and what a cell's
stored trajectories are keyed by); rollouts are paired across conditions (and a knockout
rollout with its main one) by :data:`PAIR_FIELDS`; :func:`key_text` writes the key as
``FIELD=VALUE`` pairs.

Reading validates every field; lines end at ``\n`` only (a JSON string may hold U+2028 and the
other separators :meth:`str.splitlines` would split on); blank lines are skipped; extra fields are
kept in ``extra``. Every
problem raises :class:`geocond.errors.InputError` naming the file and line (or both lines for a
duplicate key). Whether condition names and knockout modes are registered is the analysis's
check (:mod:`geocond.names`): reading accepts any.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from geocond.errors import InputError
from geocond.experiments import EXPERIMENTS, normalize_number
from geocond.stages import STAGES

BOOL_FIELDS = ("success",) + STAGES
INT_FIELDS = ("seed", "task", "episode")
VARIANT_FIELDS = tuple(e.variant_field for e in EXPERIMENTS.values() if e.variant_field is not None)
# The record's key; a record has only its own experiment's variant field (the others are None).
KEY_FIELDS = ("experiment", "condition", "seed", "task", "episode") + VARIANT_FIELDS
CELL_FIELDS = ("condition", "task")  # what one cell (a policy on a task) fixes
IDENTITY_FIELDS = tuple(f for f in KEY_FIELDS if f not in CELL_FIELDS)  # a rollout within its cell
PAIR_FIELDS = ("seed", "task", "episode")  # a rollout paired across conditions

# Written first on a line, in this order, when known.
PROVENANCE_FIELDS = ("checkpoint_sha256", "init_states_from", "eval_settings")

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
    def key_fields(self) -> dict[str, Any]:
        """The record's key as field -> value, in :data:`KEY_FIELDS` order (its variant field only)."""
        fields: dict[str, Any] = {"experiment": self.experiment, "condition": self.condition, "seed": self.seed,
                                  "task": self.task, "episode": self.episode}
        if self.variant_field is not None:
            fields[self.variant_field] = self.level
        return fields

    @property
    def key(self) -> tuple:
        """The record's unique key (:data:`KEY_FIELDS`)."""
        return key_values(self.key_fields)

    @property
    def identity(self) -> tuple:
        """Its key within its cell (:data:`IDENTITY_FIELDS`)."""
        return identity_key(self.key_fields)

    @property
    def pair_key(self) -> tuple[int, int, int]:
        """(seed, task, episode): the key paired across conditions (:data:`PAIR_FIELDS`)."""
        return key_values(self.key_fields, PAIR_FIELDS)

    def stage(self, name: str) -> bool:
        return bool(getattr(self, name))

    def to_json(self) -> dict[str, Any]:
        """The JSON object of one line (provenance first, outcome last)."""
        prov = {k: self.extra[k] for k in PROVENANCE_FIELDS if k in self.extra}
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


def key_values(fields: Mapping[str, Any], names: tuple[str, ...] = KEY_FIELDS) -> tuple:
    """The values of the key fields ``names`` in a record's or an episode's fields (unset ones are None)."""
    return tuple(fields.get(f) for f in names)


def identity_key(fields: Mapping[str, Any]) -> tuple:
    """The within-cell identity (:data:`IDENTITY_FIELDS`) of a record's or an episode's fields."""
    return key_values(fields, IDENTITY_FIELDS)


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


def parse_record(obj: object, where: str) -> EpisodeRecord:
    """Validate one decoded JSON value against the record's contract (module docstring);
    ``where`` is "file:line" for messages."""
    if not isinstance(obj, dict):
        raise InputError(f"{where}: expected a JSON object, got {_type_name(obj)}")

    def need(name: str, ok, expected: str):
        if name not in obj:
            raise InputError(f"{where}: missing field '{name}' ({expected})")
        return check(name, ok, expected)

    def check(name: str, ok, expected: str):
        value = obj[name]
        if not ok(value):
            raise InputError(
                f"{where}: field '{name}' must be {expected}, got {_type_name(value)}"
                + ("" if value is None else f" {json.dumps(value)}")
            )
        return value

    def optional(name: str, ok, expected: str, default):
        return check(name, ok, expected) if name in obj else default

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
    ints = {f: need(f, lambda v: is_int(v) and v >= 0, "a non-negative integer") for f in INT_FIELDS}
    bools = {f: need(f, lambda v: isinstance(v, bool), "a boolean (true/false)") for f in BOOL_FIELDS}
    dist = need("min_ee_obj_dist", lambda v: v is None or (is_number(v) and v >= 0),
                "a finite number >= 0 (metres), or null for an episode without an observation")
    steps = optional("steps", lambda v: is_int(v) and v >= 0, "a non-negative integer", 0)
    wall_s = optional("wall_s", lambda v: is_number(v) and v >= 0, "a finite number >= 0 (seconds)", 0.0)
    error = optional("error", lambda v: v is None or v is False or isinstance(v, str),
                     "null or the episode's error text (a string)", None)
    _check_outcome(bools, dist, error not in (None, False, ""), where)
    _check_displacement(obj.get("displacement"), bools["success"], error not in (None, False, ""), where)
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
        min_ee_obj_dist=None if dist is None else float(dist), level=level, steps=steps, error=error,
        wall_s=wall_s, extra={k: v for k, v in obj.items() if k not in known}, source=where,
    )


def _check_outcome(bools: dict[str, bool], dist: float | None, errored: bool, where: str) -> None:
    """The outcome's contract (module docstring): what no rollout can produce is rejected."""
    if bools["success"] != bools[STAGES[-1]]:
        raise InputError(
            f"{where}: field '{STAGES[-1]}' is {json.dumps(bools[STAGES[-1]])} but 'success' is "
            f"{json.dumps(bools['success'])}; expected them equal ('{STAGES[-1]}' is the task's success predicate)"
        )
    for earlier, later in zip(STAGES, STAGES[1:]):
        if bools[later] and not bools[earlier]:
            raise InputError(
                f"{where}: field '{earlier}' is false but '{later}' is true; expected cumulative stages "
                f"({' <= '.join(STAGES)}: a later stage implies the earlier ones, geocond.stages)"
            )
    if bools["success"] and errored:
        raise InputError(f"{where}: field 'error' is set but 'success' is true; expected an episode "
                         "that raised an error to be a failure")
    if dist is None and not errored:
        raise InputError(f"{where}: field 'min_ee_obj_dist' is null but 'error' is not set; expected a "
                         "distance, or null only for an episode that failed before its first observation")
    if dist is None and any(bools[s] for s in STAGES):
        raise InputError(f"{where}: field 'min_ee_obj_dist' is null but a stage is reached; expected a "
                         "distance for an episode that observed the scene")


def _check_displacement(disp, success: bool, errored: bool, where: str) -> None:
    """A placement that could not be made is a failure with its error (module docstring)."""
    if disp is None:
        return
    if not isinstance(disp, dict) or not isinstance(disp.get("valid"), bool):
        got = disp.get("valid") if isinstance(disp, dict) else disp
        raise InputError(f"{where}: field 'displacement.valid' must be a boolean (true/false), got "
                         f"{_type_name(got)} {json.dumps(got)}")
    if disp["valid"]:
        return
    if success:
        raise InputError(f"{where}: field 'displacement.valid' is false but 'success' is true; expected a placement "
                         "that could not be made to be a failure with its error (no episode starts from it)")
    if not errored:
        raise InputError(f"{where}: field 'displacement.valid' is false but 'error' is not set; expected the "
                         "reason the placement could not be made in 'error', as the rollout records it")


def parse_line(line: str | bytes, where: str) -> EpisodeRecord:
    """One line of a record file (the analysis's input and an evaluation's ``.partial``)."""
    try:
        obj = json.loads(line)
    except UnicodeDecodeError as err:
        raise InputError(f"{where}: not UTF-8 text ({err.reason} at byte {err.start})") from err
    except json.JSONDecodeError as err:
        raise InputError(f"{where}: malformed JSON: {err.msg} (column {err.colno})") from err
    return parse_record(obj, where)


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
        for lineno, line in enumerate(text.split("\n"), start=1):  # not splitlines: U+2028 is JSON text
            if not line.strip():
                continue
            where = f"{f}:{lineno}"
            rec = parse_line(line, where)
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


def key_text(rec: EpisodeRecord, separator: str = ",") -> str:
    """The record's key as ``FIELD=VALUE`` pairs ("experiment=main,condition=c0,seed=0,task=4,episode=12")."""
    return separator.join(f"{name}={key_str(value)}" for name, value in rec.key_fields.items())


def describe_key(rec: EpisodeRecord) -> str:
    """The key in a message: "(experiment=main, condition=c0, ...)"."""
    return "(" + key_text(rec, ", ") + ")"
