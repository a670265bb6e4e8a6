"""Typed settings from the workflow, and the command plumbing every ``geocond`` command shares.

Rules pass a rule's config values as one JSON object (``--settings``) so that Snakemake's
``params:`` track them; :class:`RunSettings` turns each section into its dataclass and names any key
it rejects, every section as soon as ``--settings`` is read (a value outside its field's bound, e.g.
``sim.max_steps: -1``, stops the command before any model or simulator starts). :func:`seed_value`
is the one argparse type of every ``--seed``. :func:`add_run_options` declares ``--settings``, ``--device``, ``--threads``, ``--out``
(and ``--manifest``) once for every command; :func:`run_settings` parses them and pins torch's
threads; :func:`resolve_device` is the one way a device name becomes a torch device.
"""

from __future__ import annotations

import json
from typing import Any

from geocond.errors import InputError
from geocond.model.configuration_backbone import BackboneConfig
from geocond.serialization import dataclass_from_dict
from geocond.sim.configuration import SimConfig
from geocond.train.configuration import TrainConfig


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


# ---------------------------------------------------------------------------------------------
# Command plumbing shared by every ``geocond`` command that runs a model or the simulator
# ---------------------------------------------------------------------------------------------
def add_run_options(parser, sections: tuple[str, ...], out_help: str, manifest: str | None = None,
                    several_outs: bool = False) -> None:
    """``--settings`` (a JSON object with ``sections``), ``--device``, ``--threads``, ``--out`` (one
    path, or with ``several_outs`` one or more) and, with ``manifest`` (its help text), ``--manifest``."""
    if manifest is not None:
        parser.add_argument("--manifest", required=True, help=manifest)
    parser.add_argument("--settings", default="{}", help=f"JSON object with sections {', '.join(sections)}")
    parser.add_argument("--device", default="auto", help="auto (CUDA when available) or a torch device")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--out", required=True, nargs="+" if several_outs else None, help=out_help)
    parser.set_defaults(settings_sections=tuple(sections))


def whole_number_at_least(minimum: int, why: str = ""):
    """An argparse type: a whole number >= ``minimum``; ``why`` (optional) says why."""

    def parse(text: str) -> int:
        import argparse

        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {text!r}") from None
        if value < minimum:
            reason = f" ({why})" if why else ""
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}{reason}, got {value}")
        return value

    return parse


# numpy's default_rng takes no negative seed, and the records' seeds are >= 0
seed_value = whole_number_at_least(0)


class RunSettings:
    """The typed sections of ``--settings``: ``backbone`` (BackboneConfig), ``train`` (TrainConfig),
    ``sim`` (SimConfig), ``policy`` (extra model-config fields, a dict). Each given section is
    checked when the settings are made."""

    def __init__(self, sections: dict[str, Any]):
        self.sections = sections
        for name, section in (("backbone", self.backbone), ("train", self.train), ("sim", self.sim),
                              ("policy", self.policy)):
            if name in sections:
                section()

    def backbone(self) -> BackboneConfig:
        return dataclass_from_dict(BackboneConfig, self.sections.get("backbone"), "settings.backbone")

    def train(self) -> TrainConfig:
        return dataclass_from_dict(TrainConfig, self.sections.get("train"), "settings.train")

    def sim(self, **overrides) -> SimConfig:
        return dataclass_from_dict(SimConfig, {**(self.sections.get("sim") or {}), **overrides}, "settings.sim")

    def policy(self) -> dict[str, Any]:
        values = self.sections.get("policy") or {}
        if not isinstance(values, dict):
            raise InputError("settings.policy: expected an object")
        return dict(values)


def run_settings(args) -> RunSettings:
    """Parse ``--settings`` and pin ``--threads`` (torch's intra-op threads) for this process."""
    import torch

    settings = RunSettings(parse_settings(args.settings, set(args.settings_sections)))
    if args.threads < 1:
        raise InputError(f"--threads {args.threads}: must be >= 1")
    torch.set_num_threads(args.threads)
    return settings


def resolve_device(name: str):
    """``auto`` -> CUDA if available, else CPU; anything else must be a torch device string."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError) as err:
        raise InputError(f"device: {name!r} is not a torch device ({err})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device: {name!r} requested but CUDA is not available on this machine")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise InputError(f"device: {name!r} requested but this machine has {torch.cuda.device_count()} CUDA "
                         f"device(s), cuda:0..cuda:{torch.cuda.device_count() - 1}")
    return device
