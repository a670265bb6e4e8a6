"""The optimisation settings of one training run (torch-free: the workflow and the command line
check them without importing torch)."""

from __future__ import annotations

from dataclasses import dataclass

from geocond.errors import InputError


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

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "log_every", "checkpoint_every"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"train config: field {name!r} must be >= 1; got {getattr(self, name)}")
        if self.lr <= 0:
            raise InputError(f"train config: field 'lr' must be > 0; got {self.lr}")
        if self.checkpoint_every % self.log_every:
            # Checkpoints sit on log boundaries so the curve survives a resume unchanged.
            raise InputError(f"train config: field 'checkpoint_every' ({self.checkpoint_every}) must be a "
                             f"multiple of 'log_every' ({self.log_every})")
