"""The optimisation settings of one training run (torch-free: the workflow and the command line
check them without importing torch)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from geocond.errors import InputError
from geocond.serialization import Bound, check_bounds

# A typo guard, not a budget: 10**7 optimizer steps is over 3,000x the paper's 3,000.
MAX_STEPS = 10**7


@dataclass
class TrainConfig:
    """Optimisation settings of one training run (paper profile: 3,000 steps at batch 32)."""

    steps: int = 3000
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.0
    warmup_steps: int = 100
    grad_clip: float = 1.0
    prev_action_noise_std: float = 0.05
    event_weight: float = 2.0
    event_tau: float = 3.0
    log_every: int = 50
    checkpoint_every: int = 500
    converged_max_l1: float = 0.5
    shuffle_seed: int = 0
    # torch.compile the policy's forward (inductor; every batch padded to the longest sequence, so
    # one graph serves the whole run). Compiled kernels round differently from eager ones.
    compile: bool = False

    # The range of each whole-number field and why (workflow/schemas/config.schema.yaml states the same).
    bounds: ClassVar[dict[str, Bound]] = {
        "steps": Bound(1, MAX_STEPS, "optimizer steps: at most 10**7, over 3,000x the paper's 3,000"),
        "batch_size": Bound(1, 1024, "demonstrations per batch, each a whole episode through the host: at most "
                                     "1024, 32x the paper's 32 and twice LIBERO-Spatial's 500 demonstrations"),
        "warmup_steps": Bound(0, MAX_STEPS, "steps of learning-rate warm-up: at most the bound on steps"),
        "log_every": Bound(1, MAX_STEPS, "steps between loss-curve points: at most the bound on steps"),
        "checkpoint_every": Bound(1, MAX_STEPS, "steps between checkpoints: at most the bound on steps"),
        "shuffle_seed": Bound(0, None, "a seed: numpy's default_rng takes no negative one"),
    }

    def __post_init__(self) -> None:
        check_bounds(self, self.bounds, "train config")
        if self.lr <= 0:
            raise InputError(f"train config: field 'lr' must be > 0; got {self.lr}")
        if self.checkpoint_every % self.log_every:
            # Checkpoints sit on log boundaries so the curve survives a resume unchanged.
            raise InputError(f"train config: field 'checkpoint_every' ({self.checkpoint_every}) must be a "
                             f"multiple of 'log_every' ({self.log_every})")
