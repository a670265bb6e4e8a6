"""Dataclasses to and from JSON-able dicts: the one (de)serialisation of every config and saved file.

:func:`dataclass_from_dict` builds a dataclass from a dict and names the key it rejects;
:func:`json_value` is a value as a JSON file stores it (tuples become lists), so that settings read
back from a file compare with ``==``; :func:`dataclass_to_dict` is both together. A configuration's
whole-number fields carry their :class:`Bound` (the range, and why), which :func:`check_bounds`
enforces; the workflow's schema states the same ranges (tests/test_refusals.py).
"""

from __future__ import annotations

import dataclasses
import json
import numbers
import typing
from pathlib import Path
from typing import Any, TypeVar

from geocond.errors import InputError

T = TypeVar("T")


def dataclass_from_dict(cls: type[T], values: dict[str, Any] | None, where: str) -> T:
    """Build ``cls`` from ``values``; nested dataclass fields accept dicts. Unknown keys and
    values the dataclass rejects raise InputError naming ``where`` and the key."""
    if values is not None and not isinstance(values, dict):
        raise InputError(f"{where}: expected an object, got {type(values).__name__}")
    values = dict(values or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise InputError(f"{where}: unknown key(s) {unknown}; expected a subset of {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in values.items():
        hint = hints.get(name)
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = dataclass_from_dict(hint, value, f"{where}.{name}")
        elif typing.get_origin(hint) is tuple and isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except InputError:
        raise
    except (TypeError, ValueError) as err:
        raise InputError(f"{where}: {err}") from None


@dataclasses.dataclass(frozen=True)
class Bound:
    """The whole numbers a configuration field takes: ``minimum..maximum`` (None: no upper bound),
    and ``why`` that maximum (or minimum)."""

    minimum: int
    maximum: int | None
    why: str

    def expected(self) -> str:
        return f"{self.minimum}..{self.maximum}" if self.maximum is not None else f">= {self.minimum}"


def check_bounds(obj, bounds: dict[str, Bound], what: str) -> None:
    """InputError naming ``what``, the field, its range and why, for the first field of ``obj``
    outside its :class:`Bound` (a None value, where a field allows it, is not bounded)."""
    for name, bound in bounds.items():
        value = getattr(obj, name)
        if value is None:
            continue
        whole = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        if not whole or not bound.minimum <= value <= (value if bound.maximum is None else bound.maximum):
            where = "in " if bound.maximum is not None else ""
            raise InputError(f"{what}: field {name!r} must be a whole number {where}{bound.expected()} ({bound.why}); "
                             f"got {value!r}")


def read_json_file(path, expected: str):
    """The JSON value in the file at ``path``, or an InputError naming the file and what was ``expected``."""
    try:
        return json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: not valid JSON ({err}); expected {expected}") from None


def attr_value(value):
    """An HDF5 attribute's value as JSON stores it (bytes as text, NumPy arrays and scalars as lists
    and numbers), so digests hash attributes as written and as read back alike."""
    import numpy as np

    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def json_value(value):
    """``value`` as a JSON file stores it (tuples become lists), so settings compare with ``==``."""
    return json.loads(json.dumps(value))


def dataclass_to_dict(obj) -> dict[str, Any]:
    """The fields of a dataclass instance as a JSON-able dict (nested dataclasses as dicts)."""
    return json_value(dataclasses.asdict(obj))
