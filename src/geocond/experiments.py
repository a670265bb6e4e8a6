"""The study's evaluation experiments: one registry entry each (no torch, no simulator).

Every closed-loop evaluation is one *cell*: a saved policy (``name``, ``seed``) rolled out on one
task's initial states, once per *variant*. An entry says

* where the cell's initial states come from (``init_states``): the manifest's held-out states, or
  the policy's own training states (the closed-loop fit check; the frame diagnostic, Sec. 3.3);
* what varies per episode (``variant_field``, the record field, and :class:`EpisodeVariant`, how a
  value changes the rollout): nothing (main), the world frame the policy reads (frame), the
  object's position (layout, Sec. 3.4) or the gate's input (knockout, beyond the paper);
* which cells and variants a workflow config asks for (``cells``, ``variants``), the config key
  of its tasks (``tasks_key``: one evaluation job rolls a policy out on every one of them, so the
  simulator's and the host's start-up is paid once per policy, not once per task), and the config
  key that limits the initial states per cell (``n_states_key``; None: all the source has).

The evaluation command, the rules and the analysis all read this registry; adding an experiment
is one entry here (and its mechanism in :func:`geocond.evaluate.rollout.run_episode`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Literal

Number = int | float
Cell = tuple[str, int, int]  # (policy name, seed, task)


@dataclass(frozen=True)
class EpisodeVariant:
    """How one variant value changes a rollout (None: unchanged)."""

    relabel_deg: Number | None = None  # the policy reads every pose rotated about world z
    shift_cm: Number | None = None  # the manipulated object is displaced after settling
    knockout: str | None = None  # the gate adapter's input is replaced (KNOCKOUT_MODES)


KNOCKOUT_MODES = ("zero", "shuffle")


def normalize_number(value: Number) -> Number:
    """Integral floats become ints (45.0 -> 45), so 45 and 45.0 are one key."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


@dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    init_states: Literal["heldout", "train"]
    variant_field: str | None
    variant_kind: Literal["number", "string"] | None
    episode_variant: Callable[[Any], EpisodeVariant]
    cells: Callable[[dict], list[Cell]]
    variants: Callable[[dict], list]
    n_states_key: str | None  # dotted workflow config key, e.g. "frame.n_states"
    tasks_key: str = "study.tasks"  # dotted workflow config key of its tasks (a list, or one task)

    def n_states(self, config: dict) -> int | None:
        """Initial states per cell that ``config`` asks for (None: all of the source's)."""
        if self.n_states_key is None:
            return None
        return int(config_value(config, self.n_states_key))

    def tasks(self, config: dict) -> list[int]:
        """The tasks of its cells (``tasks_key``), in config order."""
        return config_tasks(config, self.tasks_key)

    def parse_variant(self, text: str):
        """A command-line variant value as the record stores it."""
        if self.variant_kind == "number":
            return normalize_number(float(text))
        return text


def config_value(config: dict, key: str):
    """The value of a dotted key (``"layout.tasks"``) in a workflow config."""
    value = config
    for part in key.split("."):
        value = value[part]
    return value


def config_tasks(config: dict, key: str) -> list[int]:
    """The task list at a dotted key; a single task (``frame.task``) is a list of one."""
    value = config_value(config, key)
    return [int(t) for t in (value if isinstance(value, (list, tuple)) else [value])]


def _grid(names, seeds, tasks) -> list[Cell]:
    return [(str(n), int(s), int(t)) for n in names for s in seeds for t in tasks]


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "main", "every condition x seed x task on the held-out initial states (Sec. 2, Protocol)",
            "heldout", None, None, lambda v: EpisodeVariant(),
            cells=lambda c: _grid(c["study"]["conditions"], c["study"]["seeds"], c["study"]["tasks"]),
            variants=lambda c: [], n_states_key=None,
        ),
        Experiment(
            "fit", "every condition x seed x task on a few of its own training initial states: a policy "
            "that fails these cannot fit, whatever its held-out rate (beyond the paper)",
            "train", None, None, lambda v: EpisodeVariant(),
            cells=lambda c: _grid(c["study"]["conditions"], c["study"]["seeds"], c["study"]["tasks"]),
            variants=lambda c: [], n_states_key="fit.n_states",
        ),
        Experiment(
            "frame", "state-only policies on their training states, world frame rotated (Sec. 3.3)",
            "train", "angle_deg", "number", lambda v: EpisodeVariant(relabel_deg=v),
            cells=lambda c: _grid(c["frame"]["policies"], [c["frame"]["seed"]], config_tasks(c, "frame.task")),
            variants=lambda c: list(c["frame"]["angles"]), n_states_key="frame.n_states", tasks_key="frame.task",
        ),
        Experiment(
            "layout", "the manipulated object displaced after settling (Sec. 3.4)",
            "heldout", "shift_cm", "number", lambda v: EpisodeVariant(shift_cm=v),
            cells=lambda c: _grid(c["layout"]["conditions"], [c["layout"]["seed"]], config_tasks(c, "layout.tasks")),
            variants=lambda c: list(c["layout"]["shifts_cm"]), n_states_key=None, tasks_key="layout.tasks",
        ),
        Experiment(
            "knockout", "gate conditions with the gate's input knocked out at test time (beyond the paper)",
            "heldout", "knockout", "string", lambda v: EpisodeVariant(knockout=v),
            cells=lambda c: _grid(c["knockout"]["conditions"], c["knockout"]["seeds"], c["study"]["tasks"]),
            variants=lambda c: list(c["knockout"]["modes"]), n_states_key=None,
        ),
    )
}


def get_experiment(name: str) -> Experiment:
    from geocond.errors import InputError

    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise InputError(f"unknown experiment {name!r}; expected one of {', '.join(EXPERIMENTS)}") from None
