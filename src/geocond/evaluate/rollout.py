"""Closed-loop rollouts of a saved policy in LIBERO, one episode record per rollout.

Control: at every query frame the policy streams one new token (GDN state and KV cache kept
between queries) and predicts a chunk of K actions; its first ``open_loop_steps`` actions are
executed (1: receding horizon, every control step a query; K: the whole chunk), and the frames in
between only advance the per-frame features and the action history. The policy's inputs come from
:mod:`geocond.inputs` (the same code that built its training inputs), computed from what the
policy is shown (relabeled poses in the frame diagnostic), so f0 and f0-shuffled receive correct
geometry at evaluation. What varies per episode (a relabeling, a displacement, a gate knockout) is
the experiment's :class:`geocond.experiments.EpisodeVariant`.

An exception inside an episode (simulator instability, a non-finite action) ends that episode as a
failure with its error text in ``error``; it never aborts the cell.
"""

from __future__ import annotations

import contextlib
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from geocond.actions import ACTION_FRAMES, ActionHistory, executed_action
from geocond.conditions import CONDITIONS
from geocond.data.manifest import initial_states, load_manifest, training_split
from geocond.errors import InputError
from geocond.evaluate.encoders import input_encoder
from geocond.evaluate.episode import DemoStart, displacement_failure, episode_outcome, load_demo_starts, start_scene
from geocond.evaluate.partial import CellOutput
from geocond.evaluate.trajectory_files import TrajectoryRecorder, stored_action
from geocond.experiments import get_experiment
from geocond.hashing import sha256_tree
from geocond.inputs import INPUTS
from geocond.model.factory import load_policy
from geocond.model.saved_policy import SAVED_CONFIG_FILE, SavedPolicyConfig
from geocond.model.vision import VisionEncoder
from geocond.records import EpisodeRecord, identity_key
from geocond.serialization import dataclass_to_dict
from geocond.sim.configuration import rendering_differences
from geocond.sim.env import LiberoTaskEnv, build_in_background, close_when_built
from geocond.sim.frame import FrameRelabel
from geocond.stages import StageTracker


def checkpoint_sha256(policy_dir: Path) -> str:
    """SHA-256 over every file of a saved policy (relative names and bytes, sorted)."""
    root = Path(policy_dir)
    files = [p for p in root.rglob("*") if p.is_file()]
    if not files:
        raise InputError(f"{root}: no saved policy files")
    return sha256_tree(root, files)


class PolicyRunner:
    """Turns observations into actions for one loaded policy (:class:`geocond.policies.LoadedPolicy`),
    one episode at a time: ``start(instruction)``, then per step ``act(obs)`` -> the action in the
    frame of ``obs`` (the relabeled frame in the frame diagnostic), and ``executed(action)`` with
    what the simulator then executed, in that same frame. The executed actions reach the policy as
    its previous-action history (:class:`geocond.actions.ActionHistory`), each in the policy's own
    action frame, converted with the EE orientation observed when it was chosen: the rows
    :func:`geocond.actions.previous_actions` gives the trainer for a demonstration."""

    def __init__(self, loaded, vision_encoder=None):
        self.loaded = loaded
        self.policy = loaded.model.eval()
        self.tokenizer = loaded.tokenizer
        self.frame = ACTION_FRAMES[loaded.spec.action_frame]
        self.inputs = input_encoder(loaded.spec, self.policy, vision_encoder)
        self.state = None
        self.started = False
        self.open_loop_steps = int(self.policy.config.open_loop_steps)
        self.history = ActionHistory(self.policy.config.prev_action_steps)
        self._quat: np.ndarray | None = None  # EE orientation of the observation acted on last
        self._chunk: np.ndarray | None = None  # the chunk being executed, and its next action
        self._next = 0

    def start(self, instruction: str, knockout: str | None = None, rng: np.random.Generator | None = None) -> None:
        self.inputs.start(knockout, rng)
        ids, mask = (t.to(self.policy.device) for t in self.tokenizer.encode([instruction]))
        with torch.no_grad():
            self.state = self.policy.start_episode(ids, mask)
        self.started = True
        self.history = ActionHistory(self.policy.config.prev_action_steps)
        self._quat, self._chunk, self._next = None, None, 0

    @property
    def queries_next(self) -> bool:
        """Whether the next ``act`` queries the policy (and so reads the observation's images)."""
        return self._chunk is None or self._next == self.open_loop_steps

    @torch.no_grad()
    def act(self, obs) -> np.ndarray:
        """The action to execute now, in the frame of ``obs``: a query's first action, or the next
        action of the chunk being executed (converted with the orientation of ``obs``, as the
        trainer converts each demonstration action with that of its own frame)."""
        if not self.started:
            raise InputError("PolicyRunner.act: call start() first")
        quat = np.asarray(obs.ee_quat, dtype=np.float64)
        prev = self.history.next_input()
        if self.queries_next:
            inputs = self.inputs(obs, prev).to(self.policy.device)
            self._chunk, self._next = self.policy.step(self.state, inputs).double().cpu().numpy(), 0
        else:
            self.inputs.observe(obs, prev)
        action = self._chunk[self._next]
        self._next += 1
        if not np.all(np.isfinite(action)):
            raise FloatingPointError(f"policy produced a non-finite action {action.tolist()}")
        self._quat = quat
        return self.frame.to_observed(action, quat)

    def executed(self, action: np.ndarray) -> None:
        """Record what was executed after the last ``act`` (in the frame of that observation)."""
        if self._quat is None:
            raise InputError("PolicyRunner.executed: call act() first")
        self.history.append(self.frame.to_policy(np.asarray(action, dtype=np.float64), self._quat))
        self._quat = None


@dataclass
class EpisodeSpec:
    """What distinguishes one rollout from another within a cell. ``episode``: a held-out
    experiment's benchmark initial-state id; for an experiment that starts from training (fit,
    frame) the training demonstration's index (``demo_N``), whose first state ``start`` is."""

    experiment: str  # a key of geocond.experiments.EXPERIMENTS
    episode: int  # init-state id, or demo index (experiments that start from training)
    seed: int
    variant: int | float | str | None = None  # the experiment's variant value
    start: DemoStart | None = None  # the training demonstration's start (experiments from training only)

    def __post_init__(self):
        from_training = get_experiment(self.experiment).init_states == "train"
        if from_training != (self.start is not None):
            raise InputError(f"episode {self.episode} of experiment {self.experiment!r}: " + (
                "starts from a training demonstration's first state; give its start" if from_training
                else "starts from a benchmark initial state; it takes no demonstration start"))
        if self.start is not None and self.start.demo != self.episode:
            raise InputError(f"episode {self.episode}: its start is demo_{self.start.demo}'s; the episode of a "
                             "training start is its demo's index")

    @property
    def identity(self) -> dict:
        exp = get_experiment(self.experiment)
        fields = {"experiment": self.experiment, "seed": self.seed, "episode": self.episode}
        if exp.variant_field is not None:
            fields[exp.variant_field] = self.variant
        return fields


def run_episode(env, runner: PolicyRunner, spec: EpisodeSpec) -> dict:
    """One rollout; returns the outcome fields of its episode record, its ``details`` and its
    ``trajectory`` (:class:`geocond.evaluate.trajectory_files.Trajectory`); never raises for the episode."""
    started = time.perf_counter()
    variant = get_experiment(spec.experiment).episode_variant(spec.variant)
    tracker = StageTracker(env.cfg.stages)
    recorder = TrajectoryRecorder()
    relabel = FrameRelabel(variant.relabel_deg) if variant.relabel_deg else None
    out: dict = {"steps": 0, "error": None, "details": {}}
    try:
        if spec.start is not None:
            out["details"]["start_state"] = spec.start.to_record()
        obs, disp = start_scene(env, spec.episode, spec.seed, variant, spec.start)
        if disp is not None:
            out["details"]["displacement"] = disp.to_dict()
        tracker.update(obs)
        recorder.observed(obs)
        if (why := displacement_failure(variant, disp)) is not None:
            raise RuntimeError(why)
        rng = np.random.default_rng([spec.seed, spec.episode])
        runner.start(env.instruction, knockout=variant.knockout, rng=rng)
        for _ in range(env.cfg.max_steps):
            seen = relabel.observation(obs) if relabel else obs
            action = runner.act(seen)
            # Executed as the float32 values the trajectory stores, so a replay executes the same.
            executed = stored_action(executed_action(relabel.action_to_world(action) if relabel else action))
            obs = env.step(executed, render=runner.queries_next)  # images only where the policy reads them
            recorder.executed(executed)
            recorder.observed(obs)
            runner.executed(relabel.action_to_policy(executed) if relabel else executed)
            tracker.update(obs)
            out["steps"] += 1
            if obs.success:
                break
    except Exception as err:  # recorded on the episode; the cell goes on
        out["error"] = f"{type(err).__name__}: {err}"
        out["details"]["traceback"] = traceback.format_exc(limit=3)
        if not np.isfinite(tracker.min_ee_obj_dist):
            try:  # an error before the first observation: the distance in the scene as it stands
                tracker.update(env.observe(render=False))
            except Exception:
                pass
    out.update(episode_outcome(tracker, out["error"]), wall_s=time.perf_counter() - started,
               trajectory=recorder.result())
    return out


def sim_settings(cfg) -> dict:
    """A :class:`geocond.sim.env.SimConfig` as the records' ``eval_settings.sim`` store it."""
    return dataclass_to_dict(cfg)


def evaluate_cell(
    env,
    runner: PolicyRunner,
    specs: list[EpisodeSpec],
    provenance: dict,
    out_path: Path,
    log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
    output: CellOutput | None = None,
    keep_partial: bool = False,
) -> list[EpisodeRecord]:
    """Roll out every spec and write one record per line to ``out_path``.

    ``provenance``: ``condition`` (the policy's registry name), ``task``, ``checkpoint_sha256``
    and, where known, ``init_states_from`` and ``eval_settings`` (``backbone``: the host's
    settings); ``eval_settings.sim`` is always ``env``'s config. Records go to
    ``out_path + '.partial'`` as they are made, so a killed cell restarted with the same
    provenance continues where it stopped (:mod:`geocond.evaluate.partial`); the output and its
    trajectories (``.traj.npz`` beside it, :mod:`geocond.evaluate.trajectory_files`) appear only when
    the cell is complete. ``output``: the cell's :class:`CellOutput`, already entered
    (the caller took the lock before loading the policy); by default it is opened here.
    ``keep_partial``: see :meth:`CellOutput.complete`.
    """
    provenance = {**provenance, "eval_settings": {**provenance.get("eval_settings", {}), "sim": sim_settings(env.cfg)}}
    with contextlib.nullcontext(output) if output is not None else CellOutput(out_path, log) as cell:
        done = cell.reusable(provenance, [identity_key(s.identity) for s in specs])
        extra = {k: v for k, v in provenance.items() if k not in ("condition", "task")}
        records, trajectories, errors = [], [], 0
        for i, spec in enumerate(specs, 1):
            rec_key = identity_key(spec.identity)
            if rec_key in done:
                rec, traj = done[rec_key], cell.reused_trajectories[rec_key]
            else:
                outcome = run_episode(env, runner, spec)
                details, traj = outcome.pop("details"), outcome.pop("trajectory")
                rec = EpisodeRecord(experiment=spec.experiment, condition=provenance["condition"], seed=spec.seed,
                                    task=int(provenance["task"]), episode=spec.episode, level=spec.variant,
                                    extra={**extra, **details}, **outcome)
                cell.append(rec, traj)
            records.append(rec)
            trajectories.append(traj)
            errors += rec.errored
            log(
                f"[evaluate] {rec.condition} seed {spec.seed} task {rec.task} episode {spec.episode} "
                f"({i}/{len(specs)}): {'success' if rec.success else 'failure'} in {rec.steps} steps, "
                f"{rec.wall_s:.1f} s" + (f", error: {rec.error}" if rec.error else "")
            )
        cell.complete(records, trajectories, keep_partial=keep_partial)
    no_obs = sum(r.min_ee_obj_dist is None for r in records)
    log(f"[evaluate] done: {sum(r.success for r in records)}/{len(records)} successes, {errors} episode errors"
        + (f" ({no_obs} before the first observation)" if no_obs else ""))
    return records


def check_policy_fits_the_cells(exp, policy_dir, seed: int, values: list) -> None:
    """Refuse cells whose records would misdescribe the saved policy (read from its config.json,
    before anything heavy is loaded): records take the policy's seed, and a knockout needs a gate."""
    saved = SavedPolicyConfig.read(policy_dir)
    config_file = Path(policy_dir) / SAVED_CONFIG_FILE
    if int(seed) != int(saved.config.seed):
        raise InputError(f"evaluate --seed {seed}: {config_file} was trained with seed {saved.config.seed} "
                         f"(field 'config.seed'), and its records carry that seed; expected --seed {saved.config.seed}")
    knockouts = [v for v in values if exp.episode_variant(v).knockout is not None]
    if knockouts and not saved.config.condition_spec.uses_gate:
        raise InputError(f"evaluate --experiment {exp.name}: policy {saved.policy!r} ({config_file}) has no gate "
                         f"adapter to knock out; expected a policy of a gate condition "
                         f"({', '.join(c for c, spec in CONDITIONS.items() if spec.uses_gate)})")


@dataclass(frozen=True)
class ExperimentRun:
    """One experiment's part of an evaluation job: its variant values (as on the command line),
    its initial states per cell (None: all of the source's) and one output file per task."""

    experiment: str
    variants: tuple[str, ...] = ()
    n_states: int | None = None
    outs: tuple[Path, ...] = ()


def _checked_run(run: ExperimentRun, n_tasks: int):
    """``run``'s registry entry and parsed variant values; a bad run stops before anything loads."""
    exp, name = get_experiment(run.experiment), run.experiment
    if exp.variant_field is None and run.variants:
        raise InputError(f"evaluate --experiment {name}: takes no --variants (got {list(run.variants)})")
    if exp.variant_field is not None and not run.variants:
        raise InputError(f"evaluate --experiment {name}: needs --variants (values of {exp.variant_field})")
    try:
        values = [exp.parse_variant(v) for v in run.variants]
    except InputError as err:
        raise InputError(f"evaluate --variants: {err}") from None
    if (why := exp.variant_problem(values)) is not None:
        raise InputError(f"evaluate --variants: {why}")
    if run.n_states is not None and run.n_states < 1:
        raise InputError(f"evaluate --episodes {run.n_states}: expected a positive number of initial states")
    if len(run.outs) != n_tasks:
        raise InputError(f"evaluate --experiment {name}: {n_tasks} --task values but {len(run.outs)} --out files "
                         "(one per task, same order)")
    return exp, values


def evaluate_saved_policy(runs: list[ExperimentRun], policy_dir, manifest_path, tasks: list[int], seed: int,
                          settings, device) -> dict[tuple[str, int], list[EpisodeRecord]]:
    """The cells of one saved policy in each of ``runs`` (experiments of
    :data:`geocond.experiments.EXPERIMENTS`): for each task, the policy saved in ``policy_dir`` on
    that task's initial states (as each experiment says), once per variant, with ``seed`` seeding
    the simulator's resets; each run's records for a task go to its ``outs`` entry (same order as
    ``tasks``). The policy is loaded once, and each task's simulator built once, for all of them."""
    tasks = [int(t) for t in tasks]
    runs = [ExperimentRun(r.experiment, tuple(r.variants), r.n_states, tuple(Path(o) for o in r.outs))
            for r in runs]
    if not runs:
        raise InputError("evaluate: expected at least one --experiment")
    if len({r.experiment for r in runs}) != len(runs):
        raise InputError(f"evaluate --experiment {' '.join(r.experiment for r in runs)}: an experiment twice")
    checked = [_checked_run(r, len(tasks)) for r in runs]
    outs = [o for r in runs for o in r.outs]
    if len(set(tasks)) != len(tasks) or len({o.resolve() for o in outs}) != len(outs):
        raise InputError(f"evaluate: --task {tasks} and --out must not repeat a task or a file")
    # The locks and writable --out files first: a second run on a cell stops before loading anything.
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    with contextlib.ExitStack() as stack:
        cells = {out: stack.enter_context(CellOutput(out, log)) for out in outs}
        for exp, values in checked:
            check_policy_fits_the_cells(exp, policy_dir, seed, values)
        plan = [(exp, values, r.n_states, [cells[o] for o in r.outs]) for (exp, values), r in zip(checked, runs)]
        return _evaluate_locked(plan, policy_dir, manifest_path, tasks, seed, settings, device, log)


def _evaluate_locked(plan, policy_dir, manifest_path, tasks, seed, settings, device,
                     log) -> dict[tuple[str, int], list[EpisodeRecord]]:
    manifest = load_manifest(manifest_path)
    backbone_cfg = settings.backbone()
    saved = SavedPolicyConfig.read(policy_dir)
    needs_vision = INPUTS[saved.spec.inputs].needs_vision
    # State-only policies render nothing: no cameras, no GL context.
    sim_cfg = settings.sim() if needs_vision else settings.sim(cameras=[])
    if saved.rendering is not None:

        differences = rendering_differences(saved.rendering, sim_cfg.rendering())
        if differences:
            raise InputError(f"{policy_dir}: the policy was trained on images rendered otherwise than this "
                             f"evaluation renders them ({'; '.join(differences)}); rebuild the cache and retrain "
                             "with these settings, or evaluate with the training's")
    first_env = build_in_background(tasks[0], sim_cfg)  # the first task's simulator builds while the host loads
    try:
        return _evaluate_with(first_env, plan, policy_dir, manifest, tasks, seed, backbone_cfg, sim_cfg, device, log)
    finally:
        close_when_built(first_env)  # closed already unless something failed before its task ran


def _evaluate_with(first_env, plan, policy_dir, manifest, tasks, seed, backbone_cfg, sim_cfg, device,
                   log) -> dict[tuple[str, int], list[EpisodeRecord]]:
    loaded = load_policy(policy_dir, backbone_cfg)
    needs_vision = INPUTS[loaded.spec.inputs].needs_vision
    loaded.model.to(device)
    encoder = None
    if needs_vision:
        loaded.backbone.visual.to(device)
        encoder = VisionEncoder(loaded.backbone, device=device)
    runner = PolicyRunner(loaded, encoder)
    checkpoint = checkpoint_sha256(Path(policy_dir))
    several = sum(len(cells) for *_, cells in plan) > 1
    results = {}
    for i, task in enumerate(tasks):
        with first_env.result() if i == 0 else LiberoTaskEnv(task, sim_cfg) as env:
            for exp, values, n_states, cells in plan:
                specs, provenance = _cell_episodes(exp, values or [None], n_states, manifest, task, seed,
                                                   loaded.spec.name, checkpoint, backbone_cfg, log)
                results[exp.name, task] = evaluate_cell(env, runner, specs, provenance, cells[i].out, log=log,
                                                        output=cells[i], keep_partial=several)
    for *_, cells in plan:  # every cell is complete: nothing left to continue from
        for cell in cells:
            cell.discard_partial()
    return results


def _cell_episodes(exp, values, n_states, manifest, task, seed, condition, checkpoint, backbone_cfg, log):
    """One cell's episode specs and provenance (the records' shared fields)."""
    states, source = initial_states(manifest, task, exp.init_states, n_states)
    # Fit and frame start from the training demonstrations' own first states (ids: demo indices).
    starts = (load_demo_starts(training_split(manifest, task)["file"], states) if exp.init_states == "train"
              else [None] * len(states))
    provenance = {"condition": condition, "task": task, "checkpoint_sha256": checkpoint,
                  "eval_settings": {"backbone": dataclass_to_dict(backbone_cfg)}}
    if source is not None:
        provenance["init_states_from"] = source
    specs = [EpisodeSpec(experiment=exp.name, episode=int(s), seed=int(seed), variant=v, start=start)
             for v in values for s, start in zip(states, starts)]
    log(f"[evaluate] {exp.name}: {condition} seed {seed} task {task}, states {states}"
        + (f" ({source})" if source else "") + (f", {exp.variant_field} {values}" if exp.variant_field else ""))
    return specs, provenance
