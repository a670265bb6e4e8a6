"""Training demonstrations from the workflow's per-task frame caches and vision features."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geocond.conditions import FEATURE_DIMS
from geocond.errors import InputError
from geocond.train.trainer import TrainingEpisode


def load_vision(path: str | Path) -> dict[str, np.ndarray]:
    """``episodes/<demo group>/vision`` (T, cameras * D_v) of a ``geocond vision-features`` file."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such vision-features file")
    with h5py.File(path, "r") as h5:
        if "episodes" not in h5:
            raise InputError(f"{path}: no group 'episodes' (expected episodes/<demo>/vision)")
        return {name: grp["vision"][()] for name, grp in h5["episodes"].items()}


def load_training_episodes(cache_paths: list[str], vision_paths: list[str]) -> list[TrainingEpisode]:
    """Pair each cache (one task) with its vision file; every cached demo must have features."""
    from geocond.data.cache import load_cache

    if len(cache_paths) != len(vision_paths):
        raise InputError(f"training data: {len(cache_paths)} caches but {len(vision_paths)} vision files (expected one per task)")
    episodes = []
    for cache_path, vision_path in zip(cache_paths, vision_paths):
        vision = load_vision(vision_path)
        for ep in load_cache(cache_path, images=False):
            name = f"demo_{ep.demo_id}"
            if name not in vision:
                raise InputError(f"{vision_path}: no vision features for {name} of {cache_path}")
            episodes.append(
                TrainingEpisode(
                    episode_id=f"task{ep.task_id}/{name}",
                    task=ep.task_id,
                    instruction=ep.instruction,
                    actions=np.asarray(ep.actions, dtype=np.float32),
                    proprio=np.asarray(ep.proprio, dtype=np.float32),
                    vision=np.asarray(vision[name], dtype=np.float32),
                    features={fam: np.asarray(ep.feature(fam), dtype=np.float32) for fam in FEATURE_DIMS},
                    valid=np.asarray(ep.valid, dtype=bool),
                )
            )
    return episodes
