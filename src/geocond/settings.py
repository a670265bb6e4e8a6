"""Typed settings from the workflow: JSON objects -> the library's config dataclasses.

Rules pass a rule's config values as one JSON object (``--settings``) so that Snakemake's
``params:`` track them; this turns each part into its dataclass and names any key it rejects.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, TypeVar

from geocond.errors import InputError

T = TypeVar("T")


def dataclass_from_dict(cls: type[T], values: dict[str, Any] | None, where: str) -> T:
    """Build ``cls`` from ``values``; nested dataclass fields accept dicts. Unknown keys and
    values the dataclass rejects raise InputError naming ``where`` and the key."""
    values = dict(values or {})
    if not isinstance(values, dict):
        raise InputError(f"{where}: expected an object, got {type(values).__name__}")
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


def parse_settings(text: str, allowed: set[str]) -> dict[str, Any]:
    """The ``--settings`` JSON object; its top-level keys must be in ``allowed``."""
    try:
        settings = json.loads(text) if text else {}
    except json.JSONDecodeError as err:
        raise InputError(f"--settings: not valid JSON ({err})") from None
    if not isinstance(settings, dict):
        raise InputError("--settings: expected a JSON object")
    unknown = sorted(set(settings) - allowed)
    if unknown:
        raise InputError(f"--settings: unknown section(s) {unknown}; expected a subset of {sorted(allowed)}")
    return settings
