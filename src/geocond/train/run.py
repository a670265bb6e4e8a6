"""Train one registered policy (:data:`geocond.policies.POLICIES`) from the workflow's files.

The policy's entry decides what it is trained on (:func:`geocond.inputs.training_episodes`): the
study's conditions read every given task's frame cache and vision features, and their feature
families are computed at the policy's interval (its configuration's ``open_loop_steps``); the
frame diagnostic's state-only policies read one task's cache and no vision. The result is the saved policy
(``OUT/policy``, :func:`geocond.model.factory.save_policy`), ``OUT/summary.json`` and ``OUT/curve.tsv``;
``OUT/checkpoint.pt`` makes a killed run resumable: it is reused only by a run with the same
fingerprint (settings, data, backbone; :func:`geocond.train.resume.run_fingerprint`) and deleted
once the outputs are written.

Before anything is read for training, :func:`check_training_files` binds the derived files to the
manifest: each cache must be replayed from the demo file the manifest pins for its task and hold that
task's training demos (:func:`geocond.data.cache.check_cache_source`), and each vision-features file
must record the SHA-256 of the very cache it is given with (:func:`geocond.model.vision.vision_source`).
Reading them then checks their own content digests (:func:`geocond.data.cache.load_cache`,
:func:`geocond.model.vision.load_vision_features`). Any mismatch stops the run naming the file and
saying to delete it (Snakemake rebuilds it). These are checks only: what is trained on is unchanged.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from geocond.data.cache import cache_rendering, check_cache_source, load_cache
from geocond.data.manifest import verify_manifest
from geocond.errors import InputError
from geocond.hashing import sha256_file
from geocond.inputs import INPUTS, training_episodes
from geocond.model.configuration_geocond import GeocondConfig
from geocond.model.factory import create_policy, save_policy
from geocond.model.saved_policy import policy_config
from geocond.model.vision import REBUILD_VISION, load_vision_features, vision_source
from geocond.policies import get_policy
from geocond.train.loop import train_policy, write_summary
from geocond.train.resume import CHECKPOINT_FILE, remove_checkpoint


def check_training_files(manifest, caches: list[str], visions: list[str] | None) -> list[str]:
    """InputError unless every cache comes from the manifest's demos and training demos of its task and
    every vision file (``visions[k]`` for ``caches[k]``) was computed from that very cache; returns the
    caches' SHA-256."""
    for cache_path in caches:
        check_cache_source(cache_path, manifest)
    cache_sha256 = [sha256_file(p) for p in caches]
    for vision_path, cache_path, actual in zip(visions or [], caches, cache_sha256):
        recorded = vision_source(vision_path)
        if recorded["cache_sha256"] != actual:
            raise InputError(
                f"{vision_path}: computed from a cache with sha256 {recorded['cache_sha256']} "
                f"({recorded['cache_file']}), but the cache it is trained with, {cache_path}, has sha256 {actual}: "
                f"the cache changed after these features were computed, or they belong to another cache; "
                f"{REBUILD_VISION.format(path=vision_path)}")
    return cache_sha256


def train_registered_policy(name: str, seed: int, manifest, caches: list[str], visions: list[str] | None,
                            settings, device, out) -> dict:
    """Train policy ``name`` with ``settings`` (:class:`geocond.settings.RunSettings`) on ``device``,
    after verifying the split ``manifest``; returns the training summary."""
    spec = get_policy(name)
    verify_manifest(manifest)
    needs_vision = INPUTS[spec.inputs].needs_vision
    if needs_vision and (not visions or len(visions) != len(caches)):
        raise InputError(f"training data: {len(caches)} caches but {len(visions or [])} vision files "
                         f"(policy {name!r} needs one per task, same order)")
    if not needs_vision and visions:
        raise InputError(f"training data: policy {name!r} reads no vision features; got {visions}")
    backbone_cfg, train_cfg, values = settings.backbone(), settings.train(), settings.policy()
    # The control steps between the policy's frames, resolved from the policy values as the
    # configuration create_policy builds resolves it (open_loop_steps; None: the chunk).
    interval = int(policy_config(spec, seed, values, {}).open_loop_steps)
    caches_sha256 = check_training_files(manifest, caches, visions if needs_vision else None)
    episodes = []
    for k, cache_path in enumerate(caches):
        cached = load_cache(cache_path, images=False)
        if not cached:
            raise InputError(f"{cache_path}: no demonstrations")
        vision = load_vision_features(visions[k]) if needs_vision else None
        source = f"{visions[k]} ({cache_path})" if needs_vision else str(cache_path)
        episodes += training_episodes(spec, cached, vision, source=source, interval=interval)
    num_cameras = values.get("num_cameras", GeocondConfig.num_cameras)
    widths = {"proprio_dim": int(episodes[0].proprio.shape[1]),
              "vision_dim": int(episodes[0].vision.shape[1]) // max(num_cameras, 1)}
    loaded = create_policy(spec, backbone_cfg, seed, values, widths)
    if int(loaded.model.config.open_loop_steps) != interval:  # the data widths never change it
        raise InputError(f"policy {name!r}: open_loop_steps {loaded.model.config.open_loop_steps}, but its "
                         f"training features were computed at interval {interval}")
    if needs_vision:
        renderings = {json.dumps(cache_rendering(p), sort_keys=True): p for p in caches}
        if len(renderings) > 1:
            raise InputError(f"training data: the caches were rendered with different settings: {renderings}")
        loaded.rendering = json.loads(next(iter(renderings)))
    out = Path(out)
    provenance = {"policy": name, "backbone": asdict(backbone_cfg),
                  "manifest_sha256": sha256_file(manifest),
                  "caches_sha256": caches_sha256,
                  "visions_sha256": [sha256_file(p) for p in visions or []]}
    result = train_policy(loaded.model, episodes, loaded.tokenizer, train_cfg, seed, out, device=device,
                          provenance=provenance)
    result.summary.update(policy=spec.name, inputs=spec.inputs, action_frame=spec.action_frame,
                          type=spec.type, tasks=sorted({e.task for e in episodes}))
    save_policy(loaded, out / "policy")
    write_summary(result, out / "summary.json", out / "curve.tsv")
    remove_checkpoint(out / CHECKPOINT_FILE)  # the outputs are complete; nothing to resume
    return result.summary
