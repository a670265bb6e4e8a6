"""The frozen host's configuration (:class:`BackboneConfig`) and the shipped host architectures: torch-free."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from geocond.errors import InputError
from geocond.serialization import Bound, check_bounds

# Shipped architecture names -> JSON file in geocond/model/hosts/ (random-weight hosts).
ARCHITECTURES: dict[str, str] = {
    "tiny": "qwen3.5-tiny.json",
    "qwen3.5-tiny": "qwen3.5-tiny.json",
    "qwen3.5-0.8b": "qwen3.5-0.8b.json",
}
# The shipped hosts' files (architecture JSONs, the tiny host's tokenizer), inside the package.
HOSTS_DIR = ("model", "hosts")
DTYPE_NAMES = ("bfloat16", "float16", "float32")


@dataclass
class BackboneConfig:
    """Where the frozen host comes from and how it is instantiated.

    source: shipped architecture name (random init), checkpoint folder, or cached HF repo id.
    seed: random-init seed for shipped architectures (ignored for checkpoints).
    dtype: "float32" | "bfloat16" | "float16" for the frozen weights.
    attn_implementation: "sdpa" | "eager" (full-attention layers).
    """

    source: str = "tiny"
    seed: int = 0
    dtype: str = "float32"
    attn_implementation: str = "sdpa"

    # The range of each whole-number field and why (workflow/schemas/config.schema.yaml states the same).
    bounds: ClassVar[dict[str, Bound]] = {"seed": Bound(0, None, "a seed: the study's seeds are whole numbers >= 0")}

    def __post_init__(self) -> None:
        check_bounds(self, self.bounds, "backbone config")
        if self.dtype not in DTYPE_NAMES:
            raise InputError(f"backbone config: field 'dtype' is {self.dtype!r}; expected one of {sorted(DTYPE_NAMES)}")
        if self.attn_implementation not in ("sdpa", "eager"):
            raise InputError(
                f"backbone config: field 'attn_implementation' is {self.attn_implementation!r}; expected 'sdpa' or 'eager'"
            )

    @property
    def is_architecture(self) -> bool:
        return self.source in ARCHITECTURES
