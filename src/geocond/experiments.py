"""The study's evaluation experiments: one registry entry each (no torch, no simulator).

Every closed-loop evaluation is one *cell*: a saved policy (``name``, ``seed``) rolled out on one
task's initial states, once per *variant*. An entry says

* where the cell's initial states come from (``init_states``): the manifest's held-out benchmark
  states (the record's ``episode`` is the state's id), or ``"train"``: the first simulator state of
  each of the first training demonstrations the manifest lists for the task, for official and
  scripted files alike (the closed-loop fit check; the frame diagnostic, Sec. 3.3). Such a record's
  ``episode`` is the demo's index (``demo_N``), ``init_states_from`` is ``"train_demos"`` and
  ``start_state`` names the demos file (:mod:`geocond.evaluate.episode`);
* what varies per episode (``variant_field``, the record field, and :class:`EpisodeVariant`, how a
  value changes the rollout): nothing (main), the world frame the policy reads (frame), the
  object's position (layout, Sec. 3.4) or the gate's input (knockout, beyond the paper);
* which workflow config keys list its policies, seeds, tasks and variants, and limit its initial
  states per cell (``*_key``; :mod:`geocond.workflow_config` reads them: the one module that knows
  the config's shape). The workflow runs one evaluation job per cell (policy, seed and one task at
  ``tasks_key``), so one cell reruns alone; a cell's records do not depend on which cells share
  its job (each episode is seeded by the policy's seed and its own initial state);
* which experiment's job also rolls it out (``rolls_out_with``): the fit check runs in the main
  matrix's job of the same policy and task, after its held-out states, on the same simulator
  (:func:`job_experiments`). Its cells are files of their own; only the start-up is shared.

The evaluation command, the rules and the analysis all read this registry; adding an experiment
is one entry here (and its mechanism in :func:`geocond.evaluate.rollout.run_episode`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Literal

from geocond.errors import InputError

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
    # Dotted workflow config keys of its cells: the grid policies x seeds x tasks, in config order.
    # A seeds or tasks key may hold one value instead of a list (frame.seed, frame.task).
    policies_key: str
    seeds_key: str
    tasks_key: str
    variants_key: str | None = None  # None: one rollout per initial state, unchanged
    n_states_key: str | None = None  # initial states per cell; None: all of the source's
    # Another experiment of the same policies, seeds and tasks whose evaluation job of a cell also
    # runs this one's cell of that task (None: a job of its own). Each job start costs ~15 s on a
    # CPU (the host's imports, the task's simulator and renderer), as much as the fit check's own rollouts.
    rolls_out_with: str | None = None

    def parse_variant(self, text: str):
        """A command-line variant value as the record stores it: a finite number (angle_deg,
        shift_cm) or a name (knockout)."""
        if self.variant_kind != "number":
            return text
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise InputError(f"{self.variant_field} {text!r}: expected a number") from None
        if not math.isfinite(value):
            raise InputError(f"{self.variant_field} {text!r}: expected a finite number")
        return normalize_number(value)

    def variant_problem(self, values: list) -> str | None:
        """Why ``values`` cannot be the variants of one cell (each names its records: a value twice
        would give two records one key), or None."""
        if self.variant_kind == "number":
            bad = [v for v in values if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v)]
            if bad:
                return f"{bad} {'is' if len(bad) == 1 else 'are'} not finite numbers"
            values = [normalize_number(v) for v in values]
        repeated = sorted({v for v in values if values.count(v) > 1}, key=str)
        if repeated:
            return f"{repeated} repeated; expected each {self.variant_field} once"
        return None


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "main", "every condition x seed x task on the held-out initial states (Sec. 2, Protocol)",
            "heldout", None, None, lambda v: EpisodeVariant(),
            policies_key="study.conditions", seeds_key="study.seeds", tasks_key="study.tasks",
        ),
        Experiment(
            "fit", "every condition x seed x task from the first states of a few of its own training "
            "demonstrations: a policy that fails these cannot fit, whatever its held-out rate (beyond the paper)",
            "train", None, None, lambda v: EpisodeVariant(),
            policies_key="study.conditions", seeds_key="study.seeds", tasks_key="study.tasks",
            n_states_key="fit.n_states", rolls_out_with="main",
        ),
        Experiment(
            "frame", "state-only policies from their training demonstrations' first states, world frame rotated (Sec. 3.3)",
            "train", "angle_deg", "number", lambda v: EpisodeVariant(relabel_deg=v),
            policies_key="frame.policies", seeds_key="frame.seed", tasks_key="frame.task",
            variants_key="frame.angles", n_states_key="frame.n_states",
        ),
        Experiment(
            "layout", "the manipulated object displaced after settling (Sec. 3.4)",
            "heldout", "shift_cm", "number", lambda v: EpisodeVariant(shift_cm=v),
            policies_key="layout.conditions", seeds_key="layout.seed", tasks_key="layout.tasks",
            variants_key="layout.shifts_cm",
        ),
        Experiment(
            "knockout", "gate conditions with the gate's input knocked out at test time (beyond the paper)",
            "heldout", "knockout", "string", lambda v: EpisodeVariant(knockout=v),
            policies_key="knockout.conditions", seeds_key="knockout.seeds", tasks_key="study.tasks",
            variants_key="knockout.modes",
        ),
    )
}


def get_experiment(name: str) -> Experiment:
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise InputError(f"unknown experiment {name!r}; expected one of {', '.join(EXPERIMENTS)}") from None


def job_experiments(name: str) -> list[str]:
    """The experiments one evaluation job of ``name`` runs, in order: ``name`` and those that roll
    out with it (empty for an experiment that rolls out in another's job)."""
    if get_experiment(name).rolls_out_with is not None:
        return []
    return [name] + [e.name for e in EXPERIMENTS.values() if e.rolls_out_with == name]


def _check_shared_jobs() -> None:
    """An experiment shares a job only with one of its own cells' grid that has a job of its own."""
    for e in EXPERIMENTS.values():
        host = EXPERIMENTS.get(e.rolls_out_with) if e.rolls_out_with is not None else e
        grid = lambda x: (x.policies_key, x.seeds_key, x.tasks_key)  # noqa: E731
        if host is None or host.rolls_out_with is not None or grid(host) != grid(e):
            raise AssertionError(f"experiment {e.name!r}: rolls_out_with {e.rolls_out_with!r} must name an "
                                 "experiment of the same policies, seeds and tasks that has a job of its own")


_check_shared_jobs()
