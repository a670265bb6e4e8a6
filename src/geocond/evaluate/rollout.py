"""Closed-loop rollouts of a trained policy in LIBERO, one episode record per rollout.

Control: every step the policy streams one new token (GDN state and KV cache kept between steps)
and predicts a chunk of K actions; the first action of the chunk is executed (receding horizon),
so every control step sees a fresh observation. Features are computed online by
``geocond.features.OnlineFeatures`` from the poses the policy is given (relabeled ones in the
frame diagnostic), so f0 and f0-shuffled receive correct geometry at evaluation.

Test-time gate knockout (beyond the paper; what its discussion asks for):
  * ``zero``: the gate adapter's input is all zeros at every step;
  * ``shuffle``: at step t the gate receives g_s of a step s drawn uniformly from 0..t of the same
    episode (an online analogue of shuffling: the values are the episode's own, the timing is
    destroyed), from a generator seeded with (seed, episode).
Token features are untouched by a knockout.

An exception inside an episode (simulator instability, a non-finite action) ends that episode as a
failure with its error text in ``error``; it never aborts the cell.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from geocond.errors import InputError
from geocond.features import NOOP_ACTION, OnlineFeatures

KNOCKOUT_MODES = ("zero", "shuffle")


def checkpoint_sha256(adapter_dir: Path) -> str:
    """SHA-256 over every file of a saved policy (relative names and bytes, sorted)."""
    h = hashlib.sha256()
    root = Path(adapter_dir)
    files = sorted(p for p in root.rglob("*") if p.is_file())
    if not files:
        raise InputError(f"{root}: no saved policy files")
    for p in files:
        h.update(str(p.relative_to(root)).encode())
        with open(p, "rb") as fh:
            h.update(fh.read())
    return h.hexdigest()


class PolicyRunner:
    """Turns observations into actions for one policy, one episode at a time."""

    def __init__(self, policy, tokenizer, vision_encoder):
        self.policy = policy.eval()
        self.tokenizer = tokenizer
        self.vision = vision_encoder
        self.cond = policy.condition
        self.features = OnlineFeatures()  # the clock horizon the cache used (features.CLOCK_HORIZON_STEPS)
        self.knockout: str | None = None
        self._rng: np.random.Generator | None = None
        self._gate_history: list[np.ndarray] = []

    def start(self, instruction: str, knockout: str | None = None, rng: np.random.Generator | None = None) -> None:
        if knockout is not None and knockout not in KNOCKOUT_MODES:
            raise InputError(f"knockout: {knockout!r}; expected one of {KNOCKOUT_MODES}")
        if knockout is not None and self.cond.gate_features is None:
            raise InputError(f"knockout: condition {self.cond.name!r} has no gate adapter to knock out")
        ids, mask = (t.to(self.policy.device) for t in self.tokenizer.encode([instruction]))
        with torch.no_grad():
            self.state = self.policy.start_episode(ids, mask)
        self.features.reset()
        self.knockout, self._rng, self._gate_history = knockout, rng, []

    def _gate_input(self, g: np.ndarray) -> np.ndarray:
        self._gate_history.append(g)
        if self.knockout == "zero":
            return np.zeros_like(g)
        if self.knockout == "shuffle":
            return self._gate_history[int(self._rng.integers(len(self._gate_history)))]
        return g

    @torch.no_grad()
    def act(self, obs, prev_action: np.ndarray) -> np.ndarray:
        """The action to execute now, in the frame of ``obs`` (the policy's frame)."""
        from geocond.model.policy import PolicyInputs

        feats = self.features.update(obs.poses(), float(prev_action[-1]), True)
        gate_family = self.cond.gate_features
        if gate_family is not None:
            feats[gate_family] = self._gate_input(feats[gate_family])
        if self.policy.config.num_cameras:
            # Both cameras in one vision-tower call: agent-view then wrist, as in training.
            vision = self.vision.encode(np.stack([obs.images["agentview"], obs.images["wrist"]])).reshape(1, -1)
        else:
            vision = torch.zeros(1, 0)

        def row(x) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float32)).view(1, 1, -1)

        inputs = PolicyInputs(
            instruction_ids=None,
            vision=vision.view(1, 1, -1),
            proprio=row(obs.proprio),
            prev_action=row(prev_action),
            features={fam: row(feats[fam]) for fam in self.cond.feature_families},
        )
        chunk = self.policy.step(self.state, inputs.to(self.policy.device))
        action = chunk[0].double().cpu().numpy()
        if not np.all(np.isfinite(action)):
            raise FloatingPointError(f"policy produced a non-finite action {action.tolist()}")
        return action


@dataclass
class EpisodeSpec:
    """What distinguishes one rollout from another within a cell."""

    experiment: str  # "main" | "frame" | "layout" | "knockout"
    episode: int  # init-state id
    seed: int
    angle_deg: float | None = None
    shift_cm: float | None = None
    knockout: str | None = None


def run_episode(env, runner: PolicyRunner, spec: EpisodeSpec) -> dict:
    """One rollout; returns the outcome fields of its episode record (never raises for the episode)."""
    from geocond.sim.displace import displace_object
    from geocond.sim.frame import FrameRelabel
    from geocond.sim.stages import StageTracker

    started = time.perf_counter()
    tracker = StageTracker(env.cfg.stages)
    relabel = FrameRelabel(spec.angle_deg) if spec.angle_deg else None
    out: dict = {"steps": 0, "error": None}
    try:
        obs = env.reset(spec.episode, seed=spec.seed)
        if spec.shift_cm is not None:
            disp = displace_object(env, spec.shift_cm, spec.episode)
            out["displacement"] = disp.to_dict()
            obs = env.observe()
        tracker.update(obs)
        if spec.shift_cm is not None and not disp.valid:
            # No clean placement on any diagonal (displace.py): a failure, with the reason.
            raise RuntimeError(f"displacement of {spec.shift_cm} cm invalid: {'; '.join(disp.reasons)}")
        rng = np.random.default_rng([spec.seed, spec.episode])
        runner.start(env.instruction, knockout=spec.knockout, rng=rng)
        prev = NOOP_ACTION.copy()
        for _ in range(env.cfg.max_steps):
            seen = relabel.observation(obs) if relabel else obs
            action = runner.act(seen, prev)
            obs = env.step(relabel.action_to_world(action) if relabel else action)
            tracker.update(obs)
            prev = action
            out["steps"] += 1
            if obs.success:
                break
    except Exception as err:  # recorded on the episode; the cell goes on
        out["error"] = f"{type(err).__name__}: {err}"
        out["traceback"] = traceback.format_exc(limit=3)
        if not np.isfinite(tracker.min_ee_obj_dist):
            try:  # an error before the first observation: the distance in the scene as it stands
                tracker.update(env.observe(render=False))
            except Exception:
                pass
    stages = tracker.result()
    success = bool(stages["place"]) and out["error"] is None
    out.update(
        success=success,
        reach=bool(stages["reach"]),
        grasp=bool(stages["grasp"]),
        transport=bool(stages["transport"]),
        place=bool(stages["place"]) and success,
        min_ee_obj_dist=float(stages["min_ee_obj_dist"]) if np.isfinite(stages["min_ee_obj_dist"]) else None,
        wall_s=time.perf_counter() - started,
    )
    return out


def evaluate_cell(
    env,
    runner: PolicyRunner,
    specs: list[EpisodeSpec],
    key: dict,
    out_path: Path,
    log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
) -> list[dict]:
    """Roll out every spec and write one record per line to ``out_path``.

    Records go to ``out_path + '.partial'`` as they are made, so a killed cell restarted with the
    same checkpoint continues where it stopped; the output appears only when the cell is complete.
    """
    out_path = Path(out_path)
    partial = out_path.with_name(out_path.name + ".partial")
    done: dict[tuple, dict] = {}
    if partial.is_file():
        for line in partial.read_text().splitlines():
            rec = json.loads(line)
            if rec.get("checkpoint_sha256") == key.get("checkpoint_sha256"):
                done[_identity_key(rec)] = rec
    records, errors = [], 0
    with open(partial, "a") as fh:
        for i, spec in enumerate(specs, 1):
            identity = {f: getattr(spec, f) for f in IDENTITY_FIELDS if getattr(spec, f) is not None}
            rec_key = _identity_key(identity)
            if rec_key in done:
                rec = done[rec_key]
            else:
                rec = {**key, **identity}
                rec.update(run_episode(env, runner, spec))
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
            records.append(rec)
            errors += rec["error"] is not None
            log(
                f"[evaluate] {key.get('condition')} seed {spec.seed} task {key.get('task')} episode {spec.episode} "
                f"({i}/{len(specs)}): {'success' if rec['success'] else 'failure'} in {rec['steps']} steps, "
                f"{rec['wall_s']:.1f} s" + (f", error: {rec['error']}" if rec["error"] else "")
            )
    tmp = out_path.with_name(out_path.name + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in records))
    os.replace(tmp, out_path)
    partial.unlink()
    n_success = sum(r["success"] for r in records)
    log(f"[evaluate] done: {n_success}/{len(records)} successes, {errors} episode errors")
    return records


# What identifies a rollout within a cell, in a record as in an EpisodeSpec (unset ones omitted).
IDENTITY_FIELDS = ("experiment", "seed", "episode", "angle_deg", "shift_cm", "knockout")


def _identity_key(fields: dict) -> tuple:
    return tuple(fields.get(f) for f in IDENTITY_FIELDS)
