"""The names in records: conditions and knockout modes outside the registries
(:data:`geocond.policies.POLICIES`, :data:`geocond.experiments.KNOCKOUT_MODES`) are most likely
typos, which would otherwise be analysed as conditions of their own (:func:`check_names`, the
analysis's rule). The same rule guards every name that becomes part of a file path (videos,
trajectory figures): a registered name, or with ``allow_unknown`` a name that is one plain path
component (:func:`path_component`), so no record can write outside its output folder."""

from __future__ import annotations

import re
from typing import Iterable

from geocond.errors import InputError
from geocond.experiments import KNOCKOUT_MODES
from geocond.policies import POLICIES
from geocond.records import EpisodeRecord


def registered_names(field_name: str) -> tuple[str, ...]:
    """The names a record's ``condition`` or ``knockout`` may take (the library's registries)."""
    if field_name == "condition":
        return tuple(POLICIES)
    return KNOCKOUT_MODES


PATH_COMPONENT = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")


def path_component(name: str, where: str) -> str:
    """``name`` if it is one plain file-name component (letters, digits, ``._+-``, not starting
    with a dot: no ``/``, no ``..``, not absolute); otherwise an InputError naming ``where``."""
    if not isinstance(name, str) or not PATH_COMPONENT.fullmatch(name):
        raise InputError(f"{where}: {name!r} cannot name a file (expected letters, digits and ._+- , "
                         "not starting with a dot)")
    return name


def check_names(records: Iterable[EpisodeRecord], allow_unknown: bool = False,
                allow_flag: str | None = None) -> list[str]:
    """Condition names and knockout modes outside the registries (a typo such as 'C1' would become
    an extra condition). Raises InputError naming the first record with one; with
    ``allow_unknown``, returns one warning per unknown name instead. ``allow_flag``: the calling
    command's option that sets ``allow_unknown``, which the message suggests (None: the command has
    none, and the message suggests no flag)."""
    registry = {f: registered_names(f) for f in ("condition", "knockout")}
    first: dict[tuple[str, str], list] = {}
    for rec in records:
        named = [("condition", rec.condition)]
        if rec.variant_field == "knockout":
            named.append(("knockout", rec.level))
        for field_name, name in named:
            if name not in registry[field_name]:
                first.setdefault((field_name, name), [rec.source, 0])[1] += 1
    warnings = []
    for (field_name, name), (where, count) in first.items():
        expected = ", ".join(registry[field_name])
        path_component(name, f"{where}: field '{field_name}'")
        if not allow_unknown:
            hint = (f"pass {allow_flag} to analyse it as a name of its own" if allow_flag is not None
                    else "this command accepts registered names only")
            raise InputError(
                f"{where}: field '{field_name}' is {name!r}, not a registered name (expected one of "
                f"{expected}); {hint}"
            )
        warnings.append(f"{field_name} {name!r} is not a registered name ({count} record(s), first at "
                        f"{where}); analysed as a name of its own")
    return warnings
