"""State-only policies of the frame-relabeling diagnostic (Sec. 3.3).

Three policies, one :data:`STATE_POLICIES` entry each; every other function asks the registry
what a policy reads, in which frame it acts and which model it is, and never branches on a name:

``state-abs``      the frozen Qwen3.5 host (:class:`geocond.model.policy.GeocondPolicy`, condition
                   c0, ``num_cameras=0``) on the *absolute* state (22-d, world frame):
                   EE position (3), EE axis-angle (3), gripper finger qpos (2) -- the env's 8-d
                   proprio -- then object position (3) + quaternion (4) and goal position (3) +
                   quaternion (4). World-frame actions.
``state-rel``      the same host on the *relative* state (16-d): the 14-d relative geometry of
                   :func:`geocond.features.relative_geometry` (object and goal in the EE frame)
                   and the gripper qpos (2). EE-frame actions (below).
``state-abs-mlp``  a plain MLP (:class:`StateMLPPolicy`, no host, no instruction) on the absolute
                   state and the previous action, a K-chunk of world-frame actions per step:
                   the capacity control of Sec. 3.3.

Why ``state-rel`` is invariant under a relabeling G (rotation R_z about a vertical axis,
:class:`geocond.sim.frame.FrameRelabel`):

* its inputs are unchanged: ``(G T_ee)^-1 (G T_obj) = T_ee^-1 T_obj`` (likewise for the goal),
  and the gripper qpos is not a pose;
* it predicts the action in the EE frame, ``a_ee = (R_ee^T dp, R_ee^T dw, grip)`` (translation
  and rotation vector of the OSC_POSE delta expressed in the EE's frame), and before returning
  it converts to the frame it observes with the EE orientation it observes:
  ``a = (R_ee' a_ee_p, R_ee' a_ee_w, grip)``. Under G the observed orientation is
  ``R_ee' = R_z R_ee``; the rollout maps the action back with ``R_z^T``
  (``FrameRelabel.action_to_world``), giving ``R_z^T R_z R_ee a_ee = R_ee a_ee``: the same
  physical action as without relabeling;
* its previous-action input is in the EE frame too: the executed action (in the observed
  frame) rotated by the EE orientation observed *when it was chosen*, ``R_ee,t-1'^T a_t-1``,
  which is exactly the EE-frame action it produced then -- again independent of G.
  In training, ``actions[t]`` is converted with ``R_ee,t`` (the orientation of frame t), so the
  trainer's previous-action input ``actions[t-1]`` is this same quantity.

``state-abs`` and ``state-abs-mlp`` read world-frame coordinates; under G every pose entry of
their input changes (and their world-frame output is mapped by ``R_z^T``), which is what the
diagnostic probes.

Quaternion signs (our choice; the paper does not say). q and -q are the same rotation, and
LIBERO's EE orientation sits near a half-turn about a horizontal axis (w ~ 0, crossing zero
within a demo), so a fixed hemisphere rule (w >= 0, as ``FrameRelabel`` returns) flips the
sign -- and the axis-angle by ~2 pi -- from one step to the next. The absolute state therefore
uses *sign-continuous* quaternions: within an episode each quaternion is put in the hemisphere
of the previous frame's (``dot >= 0``); the first frame's is put in the hemisphere of a fixed
reference (:data:`QUAT_REFERENCES`: the gripper-down home orientation for the EE, the identity
for object and goal). The EE axis-angle is robosuite's ``quat2axisangle`` of the EE's continuous
quaternion, so on the simulator's own (continuous) quaternions it equals the env's proprio.
The state is then a function of the rotations alone, the same whether the poses come from the
simulator or from ``FrameRelabel`` (which canonicalises signs). The relative state uses rotation
matrices only, so signs never matter there.

Saved policies: ``save_pretrained(dir)`` writes the model's own files (the host's LoRA, trainable
modules and ``policy_config.json``; or the MLP's ``state_mlp.safetensors`` + ``state_mlp_config.json``)
and ``state_policy.json`` naming the registry entry; :func:`load_state_policy` reads it back.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import torch
from torch import nn

from geocond.errors import InputError
from geocond.features import (
    POSE_DIM,
    quat_normalize,
    quat_to_axisangle,
    quat_to_mat,
    relative_geometry,
    split_poses,
)

MARKER_FILE = "state_policy.json"
MARKER_FORMAT = "geocond-state-policy/1"
MLP_CONFIG_FILE = "state_mlp_config.json"
MLP_WEIGHTS_FILE = "state_mlp.safetensors"
ACTION_DIM = 7
GRIPPER_SLICE = slice(6, 8)  # gripper finger qpos inside the env's 8-d proprio

# Reference quaternions (xyzw) fixing the sign of an episode's first frame (module docstring).
QUAT_REFERENCES: dict[str, np.ndarray] = {
    "ee": np.array([1.0, 0.0, 0.0, 0.0]),  # LIBERO's gripper-down home orientation
    "obj": np.array([0.0, 0.0, 0.0, 1.0]),
    "goal": np.array([0.0, 0.0, 0.0, 1.0]),
}
_QUAT_OFFSETS = {"ee": 3, "obj": 10, "goal": 17}


# ---------------------------------------------------------------------------------------------
# Quaternion signs
# ---------------------------------------------------------------------------------------------
def continuous_quats(quats, reference, prev=None) -> np.ndarray:
    """(T, 4) quaternions with signs chosen so that consecutive rows have ``dot >= 0``; the first
    row's sign follows ``prev`` (the previous frame's, if any) or else ``reference``."""
    q = quat_normalize(np.asarray(quats, dtype=np.float64).reshape(-1, 4)).copy()
    last = np.asarray(reference if prev is None else prev, dtype=np.float64)
    for t in range(len(q)):
        if float(q[t] @ last) < 0.0:
            q[t] = -q[t]
        last = q[t]
    return q


class QuatSigns:
    """Online :func:`continuous_quats` for the three poses of a rollout (``reset`` per episode)."""

    def __init__(self):
        self.reset()

    def reset(self) -> None:
        self._prev: dict[str, np.ndarray | None] = {k: None for k in QUAT_REFERENCES}

    def apply(self, poses) -> np.ndarray:
        """(T, 21) poses with sign-continuous quaternions (continuing from the previous call)."""
        p = np.array(poses, dtype=np.float64, copy=True).reshape(-1, POSE_DIM)
        for name, off in _QUAT_OFFSETS.items():
            q = continuous_quats(p[:, off : off + 4], QUAT_REFERENCES[name], self._prev[name])
            p[:, off : off + 4] = q
            if len(q):
                self._prev[name] = q[-1]
        return p


# ---------------------------------------------------------------------------------------------
# State vectors
# ---------------------------------------------------------------------------------------------
def absolute_state(poses, gripper_qpos) -> np.ndarray:
    """(T, 22) absolute world-frame state from (T, 21) poses whose quaternions are already
    sign-continuous (:class:`QuatSigns`) and (T, 2) gripper qpos (layout: module docstring)."""
    s = split_poses(np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM))
    grip = np.asarray(gripper_qpos, dtype=np.float64).reshape(-1, 2)
    return np.concatenate(
        [s["ee_pos"], quat_to_axisangle(s["ee_quat"]), grip,
         s["obj_pos"], quat_normalize(s["obj_quat"]), s["goal_pos"], quat_normalize(s["goal_quat"])],
        axis=-1,
    )


def relative_state(poses, gripper_qpos) -> np.ndarray:
    """(T, 16): the 14-d relative geometry (EE frame) and the (T, 2) gripper qpos."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM)
    grip = np.asarray(gripper_qpos, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([relative_geometry(poses), grip], axis=-1)


@dataclass(frozen=True)
class StateVector:
    """What a state-only policy reads. ``fn(poses (T,21), gripper_qpos (T,2)) -> (T, dim)``;
    ``continuous_signs``: apply :class:`QuatSigns` to the poses first."""

    name: str
    dim: int
    fn: Callable[[np.ndarray, np.ndarray], np.ndarray]
    continuous_signs: bool


STATE_VECTORS: dict[str, StateVector] = {
    "absolute": StateVector("absolute", 22, absolute_state, continuous_signs=True),
    "relative": StateVector("relative", 16, relative_state, continuous_signs=False),
}


# ---------------------------------------------------------------------------------------------
# Action frames
# ---------------------------------------------------------------------------------------------
def _identity_rotation(ee_rot: np.ndarray) -> np.ndarray:
    return np.broadcast_to(np.eye(3), np.shape(ee_rot))


def _ee_rotation(ee_rot: np.ndarray) -> np.ndarray:
    return np.asarray(ee_rot, dtype=np.float64)


@dataclass(frozen=True)
class ActionFrame:
    """The frame a policy's actions live in. ``rotation(R_ee)`` maps policy-frame vectors to the
    observed frame; translation and rotation vector rotate with it, the gripper entry does not."""

    name: str
    rotation: Callable[[np.ndarray], np.ndarray]

    def to_observed(self, actions, ee_rot) -> np.ndarray:
        """Policy-frame actions (..., 7) -> the frame the EE orientation ``ee_rot`` (..., 3, 3) is in."""
        a = np.array(actions, dtype=np.float64, copy=True)
        r = self.rotation(ee_rot)
        a[..., 0:3] = np.einsum("...ij,...j->...i", r, a[..., 0:3])
        a[..., 3:6] = np.einsum("...ij,...j->...i", r, a[..., 3:6])
        return a

    def to_policy(self, actions, ee_rot) -> np.ndarray:
        """Inverse of :meth:`to_observed`."""
        a = np.array(actions, dtype=np.float64, copy=True)
        r = self.rotation(ee_rot)
        a[..., 0:3] = np.einsum("...ji,...j->...i", r, a[..., 0:3])
        a[..., 3:6] = np.einsum("...ji,...j->...i", r, a[..., 3:6])
        return a


ACTION_FRAMES: dict[str, ActionFrame] = {
    "world": ActionFrame("world", _identity_rotation),
    "ee": ActionFrame("ee", _ee_rotation),
}


# ---------------------------------------------------------------------------------------------
# The MLP control
# ---------------------------------------------------------------------------------------------
@dataclass
class StateMLPConfig:
    """``state-abs-mlp``'s configuration (saved as JSON next to its weights).

    condition: the registry condition the trainer's batcher consults for feature families
        (c0: none). chunk / action_dim / proprio_dim / prev_action_steps: as in
        :class:`geocond.model.policy.PolicyConfig`. hidden, layers: MLP width and number of hidden
        layers (GELU). seed: init seed.
    """

    condition: str = "c0"
    chunk: int = 8
    action_dim: int = ACTION_DIM
    proprio_dim: int = 22
    prev_action_steps: int = 1
    hidden: int = 256
    layers: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        from geocond.conditions import get_condition

        try:
            get_condition(self.condition)
        except KeyError as err:
            raise InputError(f"state MLP config: field 'condition': {err.args[0]}") from None
        for name in ("chunk", "action_dim", "proprio_dim", "hidden", "layers"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"state MLP config: field {name!r} must be >= 1; got {getattr(self, name)}")
        if int(self.prev_action_steps) < 0:
            raise InputError(f"state MLP config: field 'prev_action_steps' must be >= 0; got {self.prev_action_steps}")

    @property
    def prev_action_dim(self) -> int:
        return self.prev_action_steps * self.action_dim


@dataclass
class MLPEpisodeState:
    steps: int = 0


class StateMLPPolicy(nn.Module):
    """MLP on [proprio, prev_action] per step -> (B, T, K, action_dim). No instruction, no memory:
    streaming is the per-step forward (``start_episode`` ignores the instruction)."""

    def __init__(self, config: StateMLPConfig, spec_name: str = "state-abs-mlp"):
        super().__init__()
        self.config = config
        self.spec_name = spec_name
        self.tokenizer = _mlp_tokenizer()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            dims = [config.proprio_dim + config.prev_action_dim] + [config.hidden] * config.layers
            mods: list[nn.Module] = []
            for a, b in zip(dims[:-1], dims[1:]):
                mods += [nn.Linear(a, b), nn.GELU()]
            mods.append(nn.Linear(dims[-1], config.chunk * config.action_dim))
            self.net = nn.Sequential(*mods)

    def trainable_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def forward(self, inputs) -> torch.Tensor:
        cfg = self.config
        B, T = inputs.proprio.shape[:2]
        for name, width in (("proprio", cfg.proprio_dim), ("prev_action", cfg.prev_action_dim)):
            x = getattr(inputs, name)
            if tuple(x.shape) != (B, T, width):
                raise InputError(f"state MLP inputs: {name} has shape {tuple(x.shape)}; expected {(B, T, width)}")
        dtype = self.net[0].weight.dtype
        x = torch.cat([inputs.proprio.to(dtype), inputs.prev_action.to(dtype)], dim=-1)
        return self.net(x).view(B, T, cfg.chunk, cfg.action_dim)

    def start_episode(self, instruction_ids=None, instruction_mask=None) -> MLPEpisodeState:
        return MLPEpisodeState()

    def step(self, state: MLPEpisodeState, step_inputs) -> torch.Tensor:
        if tuple(step_inputs.proprio.shape[:2]) != (1, 1):
            raise InputError(f"state MLP step: expects B=1, T=1 inputs; got {tuple(step_inputs.proprio.shape[:2])}")
        state.steps += 1
        return self.forward(step_inputs)[0, 0]

    def save_pretrained(self, directory) -> Path:
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        save_file({k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}, directory / MLP_WEIGHTS_FILE)
        meta = {"format": "geocond-state-mlp/1", "config": asdict(self.config),
                "trainable_parameters": self.trainable_parameters()}
        (directory / MLP_CONFIG_FILE).write_text(json.dumps(meta, indent=1) + "\n")
        _write_marker(directory, self.spec_name)
        return directory

    @classmethod
    def from_pretrained(cls, directory, spec_name: str = "state-abs-mlp") -> "StateMLPPolicy":
        from safetensors.torch import load_file

        directory = Path(directory)
        cfg_path = directory / MLP_CONFIG_FILE
        if not cfg_path.is_file():
            raise InputError(f"{cfg_path}: missing (expected a policy saved by StateMLPPolicy.save_pretrained)")
        try:
            values = json.loads(cfg_path.read_text())["config"]
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            raise InputError(f"{cfg_path}: field 'config' unreadable ({err})") from None
        known = {f.name for f in fields(StateMLPConfig)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(f"{cfg_path}: unknown config fields {unknown}; expected a subset of {sorted(known)}")
        policy = cls(StateMLPConfig(**values), spec_name)
        weights = directory / MLP_WEIGHTS_FILE
        if not weights.is_file():
            raise InputError(f"{weights}: missing MLP weights")
        try:
            policy.load_state_dict(load_file(weights), strict=True)
        except RuntimeError as err:
            raise InputError(f"{weights}: tensors do not match {cfg_path} ({err})") from None
        return policy


# ---------------------------------------------------------------------------------------------
# The host-based policies
# ---------------------------------------------------------------------------------------------
class StateHostPolicy(nn.Module):
    """A :class:`geocond.model.policy.GeocondPolicy` (``.host``) that also remembers which state
    policy it is: the trainer and the runner use it exactly like the host."""

    def __init__(self, host, spec_name: str, tokenizer):
        super().__init__()
        self.host = host
        self.spec_name = spec_name
        self.tokenizer = tokenizer

    @property
    def config(self):
        return self.host.config

    @property
    def condition(self):
        return self.host.condition

    def forward(self, inputs) -> torch.Tensor:
        return self.host(inputs)

    def trainable_parameters(self) -> int:
        return self.host.trainable_parameters()

    def start_episode(self, instruction_ids, instruction_mask=None):
        return self.host.start_episode(instruction_ids, instruction_mask)

    def step(self, state, step_inputs) -> torch.Tensor:
        return self.host.step(state, step_inputs)

    def save_pretrained(self, directory) -> Path:
        directory = self.host.save_pretrained(directory)
        _write_marker(directory, self.spec_name)
        return directory


def _mlp_tokenizer():
    """The MLP ignores the instruction; the trainer and runner still encode one."""
    from geocond.model.tokenizer import ByteTokenizer, InstructionTokenizer

    return InstructionTokenizer(ByteTokenizer(ByteTokenizer.OFFSET + 256))


def _host_tokenizer(backbone_cfg):
    """The tokenizer :func:`geocond.model.tokenizer.load_tokenizer` gives the host of ``backbone_cfg``,
    without loading the host a second time."""
    from geocond.model.backbone import architecture_config
    from geocond.model.tokenizer import ByteTokenizer, HFTokenizer, InstructionTokenizer

    if backbone_cfg.is_architecture:
        return InstructionTokenizer(ByteTokenizer(int(architecture_config(backbone_cfg.source).text_config.vocab_size)))
    return InstructionTokenizer(HFTokenizer(backbone_cfg.source))


def _build_host(spec: "StatePolicySpec", backbone_cfg, seed: int, chunk: int, overrides: dict) -> StateHostPolicy:
    from geocond.model.policy import PolicyConfig, build_policy
    from geocond.settings import dataclass_from_dict

    values = {**overrides, "condition": "c0", "num_cameras": 0, "proprio_dim": spec.state.dim,
              "action_dim": ACTION_DIM, "chunk": int(chunk), "seed": int(seed)}
    cfg = dataclass_from_dict(PolicyConfig, values, f"state policy {spec.name}: policy config")
    return StateHostPolicy(build_policy(cfg, backbone_cfg), spec.name, _host_tokenizer(backbone_cfg))


def _load_host(spec: "StatePolicySpec", directory: Path, backbone_cfg) -> StateHostPolicy:
    from geocond.model.policy import GeocondPolicy

    return StateHostPolicy(GeocondPolicy.from_pretrained(directory, backbone_cfg), spec.name, _host_tokenizer(backbone_cfg))


def _build_mlp(spec: "StatePolicySpec", backbone_cfg, seed: int, chunk: int, overrides: dict) -> StateMLPPolicy:
    from geocond.settings import dataclass_from_dict

    values = {**overrides, "proprio_dim": spec.state.dim, "action_dim": ACTION_DIM, "chunk": int(chunk), "seed": int(seed)}
    return StateMLPPolicy(dataclass_from_dict(StateMLPConfig, values, f"state policy {spec.name}: MLP config"), spec.name)


def _load_mlp(spec: "StatePolicySpec", directory: Path, backbone_cfg) -> StateMLPPolicy:
    return StateMLPPolicy.from_pretrained(directory, spec.name)


@dataclass(frozen=True)
class ModelKind:
    """How a state policy's model is built and reloaded (``backbone_cfg`` is ignored by the MLP)."""

    name: str
    build: Callable[..., nn.Module]
    load: Callable[..., nn.Module]
    uses_host: bool


MODEL_KINDS: dict[str, ModelKind] = {
    "host": ModelKind("host", _build_host, _load_host, uses_host=True),
    "mlp": ModelKind("mlp", _build_mlp, _load_mlp, uses_host=False),
}


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StatePolicySpec:
    name: str
    description: str
    state_name: str  # key of STATE_VECTORS
    action_frame_name: str  # key of ACTION_FRAMES
    model_name: str  # key of MODEL_KINDS

    def __post_init__(self) -> None:
        for value, table in ((self.state_name, STATE_VECTORS), (self.action_frame_name, ACTION_FRAMES),
                             (self.model_name, MODEL_KINDS)):
            if value not in table:
                raise ValueError(f"state policy {self.name!r}: unknown entry {value!r}; known: {sorted(table)}")

    @property
    def state(self) -> StateVector:
        return STATE_VECTORS[self.state_name]

    @property
    def action_frame(self) -> ActionFrame:
        return ACTION_FRAMES[self.action_frame_name]

    @property
    def model(self) -> ModelKind:
        return MODEL_KINDS[self.model_name]

    def state_vector(self, poses, gripper_qpos, signs: QuatSigns | None = None) -> np.ndarray:
        """(T, dim) state of consecutive frames of one episode. ``signs`` carries the quaternion
        signs across calls (rollouts); without it the frames are taken as a whole episode."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, POSE_DIM)
        if self.state.continuous_signs:
            poses = (signs if signs is not None else QuatSigns()).apply(poses)
        return self.state.fn(poses, gripper_qpos)


STATE_POLICIES: dict[str, StatePolicySpec] = {
    s.name: s
    for s in (
        StatePolicySpec("state-abs", "host (c0) on absolute world-frame state; world-frame actions",
                        "absolute", "world", "host"),
        StatePolicySpec("state-rel", "host (c0) on 14-d relative geometry + gripper; EE-frame actions",
                        "relative", "ee", "host"),
        StatePolicySpec("state-abs-mlp", "MLP on absolute state + previous action; world-frame actions",
                        "absolute", "world", "mlp"),
    )
}


def get_state_policy(name: str) -> StatePolicySpec:
    try:
        return STATE_POLICIES[name]
    except KeyError:
        raise InputError(f"unknown state policy {name!r}; known: {', '.join(STATE_POLICIES)}") from None


def _spec(spec) -> StatePolicySpec:
    return spec if isinstance(spec, StatePolicySpec) else get_state_policy(spec)


# ---------------------------------------------------------------------------------------------
# Build / load
# ---------------------------------------------------------------------------------------------
def build_state_policy(spec_name: str, backbone_cfg=None, seed: int = 0, chunk: int = 8,
                       overrides: dict[str, Any] | None = None) -> nn.Module:
    """A fresh state policy. ``backbone_cfg`` (a :class:`geocond.model.backbone.BackboneConfig`) is
    needed by the host-based ones; ``overrides`` are extra fields of the model's config
    (``PolicyConfig`` for the host, :class:`StateMLPConfig` for the MLP). The result has
    ``.spec_name`` and ``.tokenizer``."""
    spec = _spec(spec_name)
    if spec.model.uses_host and backbone_cfg is None:
        raise InputError(f"state policy {spec.name!r}: needs a backbone config (it runs on the host)")
    return spec.model.build(spec, backbone_cfg, int(seed), int(chunk), dict(overrides or {}))


def _write_marker(directory: Path, spec_name: str) -> None:
    spec = get_state_policy(spec_name)
    meta = {"format": MARKER_FORMAT, "policy": spec.name, "state": spec.state_name, "state_dim": spec.state.dim,
            "action_frame": spec.action_frame_name, "model": spec.model_name}
    (Path(directory) / MARKER_FILE).write_text(json.dumps(meta, indent=1) + "\n")


def read_marker(directory) -> StatePolicySpec:
    path = Path(directory) / MARKER_FILE
    if not path.is_file():
        raise InputError(f"{path}: missing (expected a state policy saved by geocond train-state)")
    try:
        meta = json.loads(path.read_text())
        name = meta["policy"]
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise InputError(f"{path}: field 'policy' unreadable ({err})") from None
    if meta.get("format") != MARKER_FORMAT:
        raise InputError(f"{path}: field 'format' is {meta.get('format')!r}, expected {MARKER_FORMAT!r}")
    return get_state_policy(name)


def load_state_policy(directory, backbone_cfg=None) -> nn.Module:
    """Reload a state policy saved by ``save_pretrained`` (the registry entry comes from
    ``state_policy.json``)."""
    directory = Path(directory)
    spec = read_marker(directory)
    if spec.model.uses_host and backbone_cfg is None:
        raise InputError(f"{directory}: state policy {spec.name!r} needs a backbone config (it runs on the host)")
    policy = spec.model.load(spec, directory, backbone_cfg)
    if int(policy.config.proprio_dim) != spec.state.dim:
        raise InputError(f"{directory}: proprio_dim {policy.config.proprio_dim} != {spec.name}'s state width {spec.state.dim}")
    return policy


# ---------------------------------------------------------------------------------------------
# Training episodes
# ---------------------------------------------------------------------------------------------
@dataclass
class CacheEpisode:
    """The per-frame fields a state policy is trained on (a subset of
    :class:`geocond.data.cache.EpisodeFeatures`, which can be passed directly)."""

    task_id: int
    demo_id: int
    instruction: str
    actions: np.ndarray  # (T, 7) world frame
    proprio: np.ndarray  # (T, 8)
    poses: np.ndarray  # (T, 21)
    valid: np.ndarray | None = None  # (T,) bool

    @classmethod
    def from_observations(cls, observations, actions, instruction: str, task_id: int = 0, demo_id: int = 0) -> "CacheEpisode":
        """From a rollout's observations (frame t before ``actions[t]``), e.g. an expert rollout."""
        return cls(task_id=int(task_id), demo_id=int(demo_id), instruction=instruction,
                   actions=np.asarray(actions, dtype=np.float64).reshape(-1, 7),
                   proprio=np.stack([o.proprio for o in observations]),
                   poses=np.stack([o.poses() for o in observations]))


def state_training_episodes(cache_episodes: Iterable, spec) -> list:
    """Trainer episodes (:class:`geocond.train.trainer.TrainingEpisode`) for one state policy:
    vision (T, 0), proprio = the spec's state vector, actions in the spec's action frame (each
    ``actions[t]`` converted with the EE orientation of frame t), no features. Invalid frames
    (``valid`` false) get an all-zero state."""
    from geocond.train.trainer import TrainingEpisode

    spec = _spec(spec)
    out = []
    for ep in cache_episodes:
        poses = np.asarray(ep.poses, dtype=np.float64)
        actions = np.asarray(ep.actions, dtype=np.float64)
        T = len(actions)
        if poses.shape != (T, POSE_DIM):
            raise InputError(f"demo_{ep.demo_id}: poses {poses.shape}; expected {(T, POSE_DIM)}")
        valid = np.ones(T, dtype=bool) if getattr(ep, "valid", None) is None else np.asarray(ep.valid, dtype=bool)
        grip = np.asarray(ep.proprio, dtype=np.float64)[:, GRIPPER_SLICE]
        state = np.zeros((T, spec.state.dim))
        state[valid] = spec.state_vector(poses[valid], grip[valid])
        ee_rot = quat_to_mat(np.where(valid[:, None], poses[:, 3:7], [0.0, 0.0, 0.0, 1.0]))
        out.append(
            TrainingEpisode(
                episode_id=f"task{ep.task_id}/demo_{ep.demo_id}",
                task=int(ep.task_id),
                instruction=str(ep.instruction),
                actions=spec.action_frame.to_policy(actions, ee_rot).astype(np.float32),
                proprio=state.astype(np.float32),
                vision=np.zeros((T, 0), dtype=np.float32),
                features={},
                valid=valid,
            )
        )
    return out


# ---------------------------------------------------------------------------------------------
# Rollouts
# ---------------------------------------------------------------------------------------------
class StatePolicyRunner:
    """The :class:`geocond.evaluate.rollout.PolicyRunner` interface for a state policy:
    ``start(instruction)`` then ``act(obs, prev_action)`` -> the action in the frame of ``obs``
    (the relabeled frame in the frame diagnostic). ``prev_action`` is the action ``act`` returned
    last (in that frame), the no-op before the first step."""

    def __init__(self, policy, spec=None, tokenizer=None):
        self.policy = policy.eval()
        self.spec = _spec(spec if spec is not None else policy.spec_name)
        self.tokenizer = tokenizer if tokenizer is not None else policy.tokenizer
        self.signs = QuatSigns()
        self._prev_rot: np.ndarray | None = None
        self.state = None

    def start(self, instruction: str, knockout: str | None = None, rng: np.random.Generator | None = None) -> None:
        if knockout is not None:
            raise InputError(f"knockout: state policy {self.spec.name!r} has no gate adapter to knock out")
        ids, mask = self.tokenizer.encode([instruction])
        with torch.no_grad():
            self.state = self.policy.start_episode(ids, mask)
        self.signs.reset()
        self._prev_rot = None

    def state_input(self, obs) -> np.ndarray:
        """The (dim,) state the policy reads for ``obs`` (advances the quaternion-sign memory)."""
        return self.spec.state_vector(obs.poses()[None], np.asarray(obs.proprio)[None, GRIPPER_SLICE], self.signs)[0]

    @torch.no_grad()
    def act(self, obs, prev_action: np.ndarray) -> np.ndarray:
        from geocond.model.policy import PolicyInputs

        if self.state is None:
            raise InputError("StatePolicyRunner.act: call start() first")
        rot = quat_to_mat(np.asarray(obs.ee_quat, dtype=np.float64))
        prev_rot = rot if self._prev_rot is None else self._prev_rot
        prev_p = self.spec.action_frame.to_policy(np.asarray(prev_action, dtype=np.float64), prev_rot)

        def row(x) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x, dtype=np.float32)).view(1, 1, -1)

        inputs = PolicyInputs(
            instruction_ids=None,
            vision=torch.zeros(1, 1, 0),
            proprio=row(self.state_input(obs)),
            prev_action=row(prev_p),
        )
        chunk = self.policy.step(self.state, inputs)
        a_p = chunk[0].double().numpy()
        if not np.all(np.isfinite(a_p)):
            raise FloatingPointError(f"policy produced a non-finite action {a_p.tolist()}")
        self._prev_rot = rot
        return self.spec.action_frame.to_observed(a_p, rot)
