"""The simulator's settings, and which of them shape a policy's images: torch- and simulator-free.

Training frames (the cache) and rollouts must render alike: :data:`RENDER_FIELDS` are the settings
a policy's saved ``rendering`` holds and every evaluation compares (:func:`rendering_differences`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from geocond.errors import InputError
from geocond.serialization import Bound, check_bounds
from geocond.stages import StageThresholds

CAMERA_KEYS = {"agentview": "agentview", "robot0_eye_in_hand": "wrist"}


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings. ``cameras=()`` disables rendering entirely."""

    suite: str = "libero_spatial"
    camera_size: int = 128  # the paper's; the embedded profiles render 32
    cameras: tuple[str, ...] = ("agentview", "robot0_eye_in_hand")
    multisample: bool = False
    reflections: bool = False
    shadows: bool = True
    render_max_faces: int | None = 2000  # visual meshes drawn with at most this many faces; None: full meshes
    view_cull: bool = True  # skip geoms outside each camera's view (identical images, so not in RENDER_FIELDS)
    settle_steps: int = 10
    max_steps: int = 220
    hard_reset: bool = False
    stages: StageThresholds = field(default_factory=StageThresholds)

    # The range of each whole-number field and why (workflow/schemas/config.schema.yaml states the same).
    bounds: ClassVar[dict[str, Bound]] = {
        "camera_size": Bound(1, 1024, "pixels per camera side: at most 1024, 8x the paper's 128; demos store every "
                                      "frame (3 MB each at 1024), and MuJoCo's offscreen buffer fails beyond the "
                                      "GL's renderbuffer limit (16384 on EGL without a GPU)"),
        "max_steps": Bound(1, 10_000, "control steps of a rollout at 20 Hz: at most 10,000 (500 s), 45x "
                                      "LIBERO-Spatial's 220, each stored in the cell's trajectory"),
        "settle_steps": Bound(0, 10_000, "no-op steps after a reset: at most the bound on max_steps"),
    }

    def __post_init__(self) -> None:
        check_bounds(self, self.bounds, "sim config")
        for cam in self.cameras:
            if cam not in CAMERA_KEYS:
                raise InputError(
                    f"SimConfig.cameras: unknown camera {cam!r}; expected a subset of {tuple(CAMERA_KEYS)}"
                )
        if self.render_max_faces is not None and int(self.render_max_faces) < 100:
            raise InputError(f"SimConfig.render_max_faces: expected null or >= 100, got {self.render_max_faces}")

    def rendering(self) -> dict:
        """The settings that shape the images (:data:`RENDER_FIELDS`), as JSON values."""
        return {name: list(v) if isinstance(v := getattr(self, name), tuple) else v for name in RENDER_FIELDS}


# What a policy's images depend on: its training frames (the cache) and its rollouts must agree.
RENDER_FIELDS = ("camera_size", "cameras", "multisample", "reflections", "shadows", "render_max_faces")


def rendering_differences(trained: dict, evaluated: dict) -> list[str]:
    """``sim.<field>: <trained> (training) vs <evaluated> (here)`` for every render setting that differs."""
    return [f"sim.{k}: {trained.get(k)!r} in training vs {evaluated.get(k)!r} here"
            for k in RENDER_FIELDS if trained.get(k) != evaluated.get(k)]
