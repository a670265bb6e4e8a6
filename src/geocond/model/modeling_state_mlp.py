"""``state-abs-mlp``'s model: a plain MLP on the state and the previous action (Sec. 3.3's capacity
control of the frame diagnostic). No host, no instruction, no memory: streaming is the per-step
forward. Configured by :class:`geocond.model.configuration_state_mlp.StateMLPConfig`.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from geocond.errors import InputError
from geocond.files import write_with
from geocond.model.configuration_state_mlp import StateMLPConfig
from geocond.model.pretrained import PreTrainedPolicy, load_module_weights
from geocond.model.saved_policy import WEIGHTS_FILE
from geocond.model.tokenizer import ByteTokenizer, InstructionTokenizer


class StateMLPPolicy(PreTrainedPolicy):
    """MLP on [proprio, prev_action] per step -> (B, T, K, action_dim). No instruction, no memory:
    streaming is the per-step forward (``start_episode`` ignores the instruction)."""

    config_class = StateMLPConfig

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

    def start_episode(self, instruction_ids=None, instruction_mask=None) -> None:
        return None  # no memory: nothing to carry between steps

    def step(self, state: None, step_inputs) -> torch.Tensor:
        if tuple(step_inputs.proprio.shape[:2]) != (1, 1):
            raise InputError(f"state MLP step: expects B=1, T=1 inputs; got {tuple(step_inputs.proprio.shape[:2])}")
        return self.forward(step_inputs)[0, 0]

    def _save_weights(self, directory: Path) -> None:
        from safetensors.torch import save_file

        state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        write_with(directory / WEIGHTS_FILE, lambda path: save_file(state, path))

    def _load_weights(self, directory: Path) -> None:
        load_module_weights(self, directory / WEIGHTS_FILE, "MLP weights")


def mlp_tokenizer() -> InstructionTokenizer:
    """The MLP ignores the instruction; the trainer and runner still encode one."""
    return InstructionTokenizer(ByteTokenizer(ByteTokenizer.OFFSET + 256))
