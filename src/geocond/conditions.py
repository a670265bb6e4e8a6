"""The study's condition matrix (Table 1): one registry entry per condition.

Every other module asks this registry what a condition feeds where; none branches on a
condition's name. Adding a condition is adding one ``Condition`` to ``CONDITIONS``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from geocond.errors import InputError
from geocond.features import FEATURE_DIMS  # the feature families' widths (geocond.features)

Pathway = Literal["none", "tokens", "decay_gate"]


@dataclass(frozen=True)
class Condition:
    """What one condition adds to the shared c0 policy.

    token_features: feature family concatenated before the input projection, or None.
    token_embed_dim: if set, token features pass through Linear(d, token_embed_dim) + GELU
        first (c1's 6->2 MLP); if None they are concatenated raw (c2).
    gate_features: feature family driving the decay-gate adapter of Eq. 1, or None.
    shuffle_gate_features_in_training: permute the gate features over valid timesteps within
        each episode during training only (f0-shuffled); evaluation always sees correct features.
    """

    name: str
    pathway: Pathway
    content: str
    role: str
    token_features: str | None = None
    token_embed_dim: int | None = None
    gate_features: str | None = None
    shuffle_gate_features_in_training: bool = False

    def __post_init__(self) -> None:
        for family in (self.token_features, self.gate_features):
            if family is not None and family not in FEATURE_DIMS:
                raise ValueError(f"condition {self.name!r}: unknown feature family {family!r}")
        if self.token_embed_dim is not None and self.token_features is None:
            raise ValueError(f"condition {self.name!r}: token_embed_dim needs token_features")
        if self.shuffle_gate_features_in_training and self.gate_features is None:
            raise ValueError(f"condition {self.name!r}: shuffling needs gate_features")

    @property
    def uses_gate(self) -> bool:
        return self.gate_features is not None

    @property
    def feature_families(self) -> tuple[str, ...]:
        """Feature families this condition consumes, in a stable order."""
        return tuple(f for f in (self.token_features, self.gate_features) if f is not None)


CONDITIONS: dict[str, Condition] = {
    c.name: c
    for c in (
        Condition("c0", "none", "no object/goal geometry", "baseline"),
        Condition("c1", "tokens", "same g_t via 6->2 MLP", "matched-input control",
                  token_features="g", token_embed_dim=2),
        Condition("c2", "tokens", "relative geometry (14-d concat)", "pathway A",
                  token_features="rel14"),
        Condition("f0", "decay_gate", "invariant increments g_t", "pathway B",
                  gate_features="g"),
        Condition("f0-shuffled", "decay_gate", "shuffled training g_t", "alignment control",
                  gate_features="g", shuffle_gate_features_in_training=True),
        Condition("b1", "decay_gate", "token clock", "content control",
                  gate_features="clock"),
    )
}


def get_condition(name: str) -> Condition:
    try:
        return CONDITIONS[name]
    except KeyError:
        raise InputError(f"unknown condition {name!r}; known: {', '.join(CONDITIONS)}") from None


# The paired contrasts Sec. 3 reports beyond "every condition vs the baseline", as (a, b) with
# "wins" where a succeeded and b failed: matched input (c1 - f0), pathway A vs B (c2 - f0),
# training alignment (f0 - f0-shuffled) and gate content (f0 - b1). `geocond analyze` runs them by
# default, and config/config.yaml's analysis.contrasts mirrors this list (a test checks it).
STUDY_CONTRASTS: tuple[tuple[str, str], ...] = (
    ("c1", "f0"),
    ("c2", "f0"),
    ("f0", "f0-shuffled"),
    ("f0", "b1"),
)
