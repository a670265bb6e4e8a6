"""``state-abs-mlp``'s model: a plain MLP on the state and the previous action (Sec. 3.3's capacity
control of the frame diagnostic). No host, no instruction, no memory: streaming is the per-step
forward. Saved as ``state_mlp.safetensors`` + ``state_mlp_config.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from torch import nn

from geocond.actions import ACTION_DIM, CHUNK, open_loop_problem
from geocond.errors import InputError
from geocond.model.interface import PreTrainedPolicy

MLP_CONFIG_FILE = "state_mlp_config.json"
MLP_WEIGHTS_FILE = "state_mlp.safetensors"


@dataclass
class StateMLPConfig:
    """``state-abs-mlp``'s configuration (saved as JSON next to its weights).

    condition: the registry condition the trainer's batcher consults for feature families
        (c0: none). chunk / open_loop_steps / action_dim / proprio_dim / prev_action_steps: as in
        :class:`geocond.model.policy.PolicyConfig`. hidden, layers: MLP width and number of hidden
        layers (GELU). seed: init seed.
    """

    condition: str = "c0"
    chunk: int = CHUNK
    open_loop_steps: int = 1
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
        if (why := open_loop_problem(self.chunk, self.open_loop_steps)) is not None:
            raise InputError(f"state MLP config: field 'open_loop_steps': {why}")

    @property
    def prev_action_dim(self) -> int:
        return self.prev_action_steps * self.action_dim


@dataclass
class MLPEpisodeState:
    steps: int = 0


class StateMLPPolicy(PreTrainedPolicy):
    """MLP on [proprio, prev_action] per step -> (B, T, K, action_dim). No instruction, no memory:
    streaming is the per-step forward (``start_episode`` ignores the instruction)."""

    def __init__(self, config: StateMLPConfig):
        super().__init__()
        self.config = config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            dims = [config.proprio_dim + config.prev_action_dim] + [config.hidden] * config.layers
            mods: list[nn.Module] = []
            for a, b in zip(dims[:-1], dims[1:]):
                mods += [nn.Linear(a, b), nn.GELU()]
            mods.append(nn.Linear(dims[-1], config.chunk * config.action_dim))
            self.net = nn.Sequential(*mods)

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
        return directory

    @classmethod
    def from_pretrained(cls, directory) -> "StateMLPPolicy":
        from geocond.model.interface import load_weights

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
        policy = cls(StateMLPConfig(**values))
        weights = directory / MLP_WEIGHTS_FILE
        try:
            policy.load_state_dict(load_weights(weights, "MLP weights"), strict=True)
        except RuntimeError as err:
            raise InputError(f"{weights}: tensors do not match {cfg_path} ({err})") from None
        return policy


def mlp_tokenizer():
    """The MLP ignores the instruction; the trainer and runner still encode one."""
    from geocond.model.tokenizer import ByteTokenizer, InstructionTokenizer

    return InstructionTokenizer(ByteTokenizer(ByteTokenizer.OFFSET + 256))
