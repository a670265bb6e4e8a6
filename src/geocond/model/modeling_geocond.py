"""The geocond policy: frozen Qwen3.5 text model + LoRA, one token per query frame, chunked action head.

Sequence fed to the text model (as ``inputs_embeds``; the transformers forward is used as is):

    [instruction tokens (frozen embeddings)] [step_1] [step_2] ... [step_T]

step_t = input_proj([0.22 * vision_t, proprio_t, prev_action_t, token_features_t]) where the token
features are whatever the condition's registry entry says (none for c0, raw rel14 for c2,
Linear(6->2)+GELU of g for c1). Decay-gate conditions (f0, f0-shuffled, b1) instead drive the
``DecayGateAdapter`` hooked into every GDN layer's ``in_proj_a``. The hidden state at step_t goes
through the action head, a 512-unit MLP, to a chunk of K actions: output (B, T, K, action_dim).

Nothing here branches on a condition's name: ``geocond.conditions`` says what each one feeds where.
The policy implements :class:`geocond.model.pretrained.PreTrainedPolicy`; its configuration is
:class:`geocond.model.configuration_geocond.GeocondConfig`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from geocond.contracts import PolicyInputs
from geocond.errors import InputError
from geocond.features import FEATURE_DIMS
from geocond.files import write_text, write_with
from geocond.model.backbone import Backbone, gdn_layers, load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.configuration_geocond import FORBIDDEN_LORA_TARGETS, GeocondConfig
from geocond.model.gate import DecayGateAdapter
from geocond.model.pretrained import PreTrainedPolicy, load_weights
from geocond.model.saved_policy import WEIGHTS_FILE, BackboneIdentity

LORA_DIR = "lora"


@dataclass
class EpisodeState:
    """Streaming state: the transformers cache (GDN recurrent + conv states, attention KV)."""

    cache: Any
    batch_size: int
    prefix_len: int
    attention_mask: torch.Tensor | None = None  # (B, prefix + tokens so far) when the prefix is padded


class TokenFeatureEmbed(nn.Module):
    """c1's token adapter: Linear(d -> e) + GELU."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)
        self.act = nn.GELU()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.linear(x))


class ActionHead(nn.Module):
    """Linear(H, hidden) + GELU + Linear(hidden, K * action_dim)."""

    def __init__(self, hidden_size: int, hidden: int, chunk: int, action_dim: int):
        super().__init__()
        self.chunk, self.action_dim = chunk, action_dim
        self.fc1 = nn.Linear(hidden_size, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, chunk * action_dim)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        out = self.fc2(self.act(self.fc1(h)))
        return out.view(*h.shape[:-1], self.chunk, self.action_dim)


def module_seed(seed: int, module: str) -> int:
    """A seed for one module's initial weights, derived from the run's seed and the module's name."""
    digest = hashlib.sha256(f"{int(seed)}/{module}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & ((1 << 63) - 1)


@contextlib.contextmanager
def seeded(seed: int, module: str):
    """Torch's global generator seeded for ``module`` inside, restored after (modules and peft
    initialise from the global generator)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(module_seed(seed, module))
        yield


@torch.no_grad()
def init_input_projection(linear: nn.Linear, shared_dim: int, seed: int) -> None:
    """torch's Linear initialisation for the columns every condition has (the first ``shared_dim``:
    vision, proprio, previous actions), from the ``input_proj`` seed, and the same distribution for a
    condition's extra token-feature columns from a seed of their own. The bound is the shared width's,
    so with one seed c0, c1 and c2 start with the same shared columns (and bias)."""
    if linear.weight.is_meta:  # parameter accounting: no values to draw
        return
    bound = 1.0 / math.sqrt(shared_dim) if shared_dim > 0 else 0.0
    with seeded(seed, "input_proj"):
        shared = nn.Linear(shared_dim, linear.out_features, bias=linear.bias is not None)  # torch's own init
    linear.weight[:, :shared_dim] = shared.weight.to(linear.weight.dtype)
    if linear.bias is not None:
        linear.bias.copy_(shared.bias)
    extra = linear.in_features - shared_dim
    if extra:
        g = torch.Generator().manual_seed(module_seed(seed, "input_proj.token_features"))
        linear.weight[:, shared_dim:] = (torch.rand(linear.out_features, extra, generator=g) * 2 - 1) * bound


class GeocondPolicy(PreTrainedPolicy):
    """See the module docstring. Build with :func:`geocond.model.factory.build_policy`; reload with
    ``from_pretrained(directory, backbone_cfg=..., backbone=...)``."""

    config_class = GeocondConfig

    def __init__(self, config: GeocondConfig, backbone: Backbone):
        super().__init__()
        from peft import LoraConfig, get_peft_model

        if config.vision_dim is None:
            config = replace(config, vision_dim=backbone.vision_dim)
        self.config = config
        self.condition_spec = config.condition_spec
        self._backbone_identity = backbone.identity
        self.hidden_size = backbone.hidden_size
        text = backbone.text
        if any("lora_" in n for n, _ in text.named_parameters()):
            raise InputError(
                f"backbone {backbone.source!r} already carries a policy's LoRA: load a fresh backbone per policy"
            )
        self.backbone_dtype = next(text.parameters()).dtype
        cond = self.condition_spec

        # Each module draws its initial weights from its own seed, derived from (seed, module): with
        # one seed, conditions start from the same shared weights and differ only in what they add.
        with seeded(config.seed, "lora"):
            lora = LoraConfig(
                r=config.lora_rank,
                lora_alpha=config.lora_alpha,
                lora_dropout=config.lora_dropout,
                target_modules=list(config.lora_targets),
                bias="none",
            )
            self.text = get_peft_model(text, lora)

        token_dim = 0
        self.token_embed: nn.Module | None = None
        if cond.token_features is not None:
            raw = FEATURE_DIMS[cond.token_features]
            if cond.token_embed_dim is not None:
                with seeded(config.seed, "token_embed"):
                    self.token_embed = TokenFeatureEmbed(raw, cond.token_embed_dim)
                token_dim = cond.token_embed_dim
            else:
                token_dim = raw
        shared_dim = config.num_cameras * config.vision_dim + config.proprio_dim + config.prev_action_dim
        self.input_dim = shared_dim + token_dim
        self.input_proj = nn.Linear(self.input_dim, self.hidden_size, bias=config.input_proj_bias)
        init_input_projection(self.input_proj, shared_dim, config.seed)

        self.gate: DecayGateAdapter | None = None
        if cond.gate_features is not None:
            layers = gdn_layers(self.base_text)
            heads = layers[0][1].in_proj_a.out_features
            with seeded(config.seed, "gate"):
                self.gate = DecayGateAdapter(len(layers), heads, FEATURE_DIMS[cond.gate_features], config.gate_init_std)

        with seeded(config.seed, "head"):
            self.head = ActionHead(self.hidden_size, config.head_hidden, config.chunk, config.action_dim)

        if self.gate is not None:
            self.gate.attach(gdn_layers(self.base_text))
        self._check_frozen()

    # -- structure --------------------------------------------------------------------------------
    @property
    def base_text(self):
        """The (LoRA-injected) ``Qwen3_5TextModel``."""
        return self.text.get_base_model()

    @property
    def embed_tokens(self) -> nn.Embedding:
        return self.base_text.embed_tokens

    def own_modules(self) -> dict[str, nn.Module]:
        """Trainable modules outside LoRA (saved as safetensors)."""
        mods = {"input_proj": self.input_proj, "head": self.head}
        if self.token_embed is not None:
            mods["token_embed"] = self.token_embed
        if self.gate is not None:
            mods["gate"] = self.gate
        return mods

    def _check_frozen(self) -> None:
        for name, p in self.text.named_parameters():
            is_lora = "lora_" in name
            if p.requires_grad != is_lora:
                raise RuntimeError(f"parameter {name}: requires_grad={p.requires_grad} (LoRA only must train)")
            if is_lora and any(f".{t}." in name for t in FORBIDDEN_LORA_TARGETS):
                raise RuntimeError(f"LoRA reached a GDN decay projection: {name}")

    def trainable_breakdown(self) -> dict[str, int]:
        out = {"lora": sum(p.numel() for n, p in self.text.named_parameters() if p.requires_grad)}
        for name, mod in self.own_modules().items():
            out[name] = sum(p.numel() for p in mod.parameters() if p.requires_grad)
        return out

    @property
    def device(self) -> torch.device:
        return self.input_proj.weight.device

    # -- inputs -----------------------------------------------------------------------------------
    def _feature(self, inputs: PolicyInputs, family: str, B: int, T: int) -> torch.Tensor:
        if family not in inputs.features:
            raise InputError(
                f"policy inputs: condition {self.condition_spec.name!r} needs feature family {family!r} "
                f"in PolicyInputs.features (got {sorted(inputs.features) or 'none'})"
            )
        x = inputs.features[family]
        want = (B, T, FEATURE_DIMS[family])
        if tuple(x.shape) != want:
            raise InputError(f"policy inputs: features[{family!r}] has shape {tuple(x.shape)}; expected {want}")
        return x

    def step_tokens(self, inputs: PolicyInputs) -> torch.Tensor:
        """(B, T, H) step embeddings from the per-step inputs."""
        cfg = self.config
        if inputs.vision.ndim != 3:
            raise InputError(f"policy inputs: vision must be (B, T, D); got {tuple(inputs.vision.shape)}")
        B, T, _ = inputs.vision.shape
        for name, width in (
            ("vision", cfg.num_cameras * cfg.vision_dim),
            ("proprio", cfg.proprio_dim),
            ("prev_action", cfg.prev_action_dim),
        ):
            x = getattr(inputs, name)
            if tuple(x.shape) != (B, T, width):
                raise InputError(f"policy inputs: {name} has shape {tuple(x.shape)}; expected {(B, T, width)}")
        dtype = self.input_proj.weight.dtype
        parts = [inputs.vision.to(dtype) * cfg.vision_scale, inputs.proprio.to(dtype), inputs.prev_action.to(dtype)]
        fam = self.condition_spec.token_features
        if fam is not None:
            f = self._feature(inputs, fam, B, T).to(dtype)
            parts.append(self.token_embed(f) if self.token_embed is not None else f)
        return self.input_proj(torch.cat(parts, dim=-1))

    def _gate_features(self, inputs: PolicyInputs, B: int, T: int) -> torch.Tensor | None:
        fam = self.condition_spec.gate_features
        if fam is None:
            return None
        return self._feature(inputs, fam, B, T).to(self.gate.weight.dtype)

    def _prefix(self, ids: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        if ids is None or ids.ndim != 2 or ids.dtype != torch.long:
            raise InputError("policy inputs: instruction_ids must be a (B, L) long tensor")
        if mask is not None:
            if mask.shape != ids.shape:
                raise InputError(f"policy inputs: instruction_mask {tuple(mask.shape)} != instruction_ids {tuple(ids.shape)}")
            mask = mask.to(torch.bool)
            # a compiled forward keeps the mask: the data-dependent branch would split its graph
            if not torch.compiler.is_compiling() and bool(mask.all()):
                mask = None
        return self.embed_tokens(ids), mask

    def _run_text(self, embeds, attention_mask, gate_feats, gate_mask, cache=None, use_cache=False):
        embeds = embeds.to(self.backbone_dtype)
        am = None if attention_mask is None else attention_mask.to(torch.long)
        if self.gate is not None:
            with self.gate.conditioning(gate_feats, gate_mask):
                out = self.text(inputs_embeds=embeds, attention_mask=am, cache=cache, use_cache=use_cache)
        else:
            out = self.text(inputs_embeds=embeds, attention_mask=am, cache=cache, use_cache=use_cache)
        return out.last_hidden_state

    def _head(self, h: torch.Tensor) -> torch.Tensor:
        return self.head(h.to(self.head.fc1.weight.dtype))

    # -- full-sequence forward (training) ---------------------------------------------------------
    def forward(self, inputs: PolicyInputs) -> torch.Tensor:
        """Actions (B, T, K, action_dim) for every step, causal over steps, after the instruction."""
        prefix, pmask = self._prefix(inputs.instruction_ids, inputs.instruction_mask)
        steps = self.step_tokens(inputs)
        B, T, _ = steps.shape
        if prefix.shape[0] != B:
            raise InputError(f"policy inputs: instruction batch {prefix.shape[0]} != step batch {B}")
        L = prefix.shape[1]
        embeds = torch.cat([prefix.to(steps.dtype), steps], dim=1)
        attention_mask = None
        if pmask is not None:
            attention_mask = torch.cat([pmask, torch.ones(B, T, dtype=torch.bool, device=pmask.device)], dim=1)
        gate_feats = gate_mask = None
        g = self._gate_features(inputs, B, T)
        if g is not None:
            gate_feats = torch.cat([g.new_zeros(B, L, g.shape[-1]), g], dim=1)
            gate_mask = torch.cat(
                [torch.zeros(B, L, dtype=torch.bool, device=g.device), torch.ones(B, T, dtype=torch.bool, device=g.device)],
                dim=1,
            )
        h = self._run_text(embeds, attention_mask, gate_feats, gate_mask)
        return self._head(h[:, L:])

    # -- streaming (evaluation) -------------------------------------------------------------------
    def start_episode(self, instruction_ids: torch.Tensor, instruction_mask: torch.Tensor | None = None) -> EpisodeState:
        """Run the instruction prefix once and keep the cache for ``step``."""
        from transformers import DynamicCache

        prefix, pmask = self._prefix(instruction_ids, instruction_mask)
        B, L, _ = prefix.shape
        cache = DynamicCache(config=self.base_text.config)
        gate_feats = gate_mask = None
        if self.gate is not None:
            gate_feats = prefix.new_zeros(B, L, self.gate.feature_dim, dtype=self.gate.weight.dtype)
            gate_mask = torch.zeros(B, L, dtype=torch.bool, device=prefix.device)
        self._run_text(prefix, pmask, gate_feats, gate_mask, cache=cache, use_cache=True)
        return EpisodeState(cache=cache, batch_size=B, prefix_len=L, attention_mask=pmask)

    def step_batch(self, state: EpisodeState, step_inputs: PolicyInputs) -> torch.Tensor:
        """Advance the episode by the T steps in ``step_inputs``: actions (B, T, K, action_dim)."""
        steps = self.step_tokens(step_inputs)
        B, T, _ = steps.shape
        if B != state.batch_size:
            raise InputError(f"policy step: batch {B} != episode batch {state.batch_size}")
        attention_mask = state.attention_mask
        if attention_mask is not None:
            attention_mask = torch.cat([attention_mask, attention_mask.new_ones(B, T)], dim=1)
        g = self._gate_features(step_inputs, B, T)
        gate_mask = None if g is None else torch.ones(B, T, dtype=torch.bool, device=g.device)
        h = self._run_text(steps, attention_mask, g, gate_mask, cache=state.cache, use_cache=True)
        state.attention_mask = attention_mask
        return self._head(h)

    def step(self, state: EpisodeState, step_inputs: PolicyInputs) -> torch.Tensor:
        """One control step of one episode (B = 1, T = 1): the action chunk (K, action_dim)."""
        if step_inputs.vision.shape[:2] != (1, 1):
            raise InputError(
                f"policy step: expects B=1, T=1 inputs; got {tuple(step_inputs.vision.shape[:2])} (use step_batch)"
            )
        return self.step_batch(state, step_inputs)[0, 0]

    # -- persistence ------------------------------------------------------------------------------
    def own_state_dict(self) -> dict[str, torch.Tensor]:
        out = {}
        for name, mod in self.own_modules().items():
            for k, v in mod.state_dict().items():
                out[f"{name}.{k}"] = v.detach().contiguous().cpu()
        return out

    @property
    def backbone_identity(self) -> BackboneIdentity:
        return self._backbone_identity

    def _save_weights(self, directory: Path) -> None:
        """LoRA via peft (``lora/``), the other trainable modules as safetensors."""
        from safetensors.torch import save_file

        self.text.save_pretrained(directory / LORA_DIR)
        _sort_target_modules(directory / LORA_DIR / "adapter_config.json")
        state = self.own_state_dict()
        write_with(directory / WEIGHTS_FILE, lambda path: save_file(state, path))

    @classmethod
    def _from_config(cls, config: GeocondConfig, backbone_cfg: BackboneConfig | None = None,
                     backbone: Backbone | None = None) -> "GeocondPolicy":
        """On the host ``backbone_cfg`` describes, or on ``backbone``, an already loaded, not yet
        wrapped host (lets a caller reuse its vision tower and tokenizer)."""
        if backbone is None:
            if backbone_cfg is None:
                raise InputError("a geocond policy needs its host: pass backbone_cfg or backbone")
            backbone = load_backbone(backbone_cfg)
        return cls(config, backbone)

    def _load_weights(self, directory: Path) -> None:
        from peft.utils import set_peft_model_state_dict

        lora_file = directory / LORA_DIR / "adapter_model.safetensors"
        result = set_peft_model_state_dict(self.text, load_weights(lora_file, "LoRA weights"))
        missing_lora = [k for k in getattr(result, "missing_keys", []) if "lora_" in k]
        if missing_lora or getattr(result, "unexpected_keys", []):
            raise InputError(f"{lora_file}: LoRA keys do not match the policy config ({missing_lora[:3]} ...)")
        state = load_weights(directory / WEIGHTS_FILE, "policy weights")
        for name, mod in self.own_modules().items():
            sub = {k[len(name) + 1:]: v for k, v in state.items() if k.startswith(name + ".")}
            try:
                mod.load_state_dict(sub, strict=True)
            except RuntimeError as err:
                raise InputError(f"{directory / WEIGHTS_FILE}: module {name!r} does not match the config ({err})") from None
        extra = set(state) - {k for k in state if k.split(".", 1)[0] in self.own_modules()}
        if extra:
            raise InputError(f"{directory / WEIGHTS_FILE}: unexpected tensors {sorted(extra)[:5]}")


def _sort_target_modules(path: Path) -> None:
    """peft writes ``target_modules`` in set order, which changes with Python's per-process string
    hashing; sorted, the saved folder (and its ``checkpoint_sha256``) is the same in every run."""
    meta = json.loads(path.read_text())
    if isinstance(meta.get("target_modules"), list):
        meta["target_modules"] = sorted(meta["target_modules"])
        write_text(path, json.dumps(meta, indent=2, sort_keys=True) + "\n")
