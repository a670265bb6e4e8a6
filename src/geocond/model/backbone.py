"""The frozen host: Qwen3.5 (text model + vision tower) from one checkpoint, or a tiny random one.

``BackboneConfig.source`` is one of

* a shipped architecture name (``"tiny"`` = ``"qwen3.5-tiny"``, ``"qwen3.5-0.8b"``): the JSON config
  under ``geocond/model/hosts/`` instantiated with random weights from ``seed`` (or on the meta device,
  without weights, for parameter accounting). ``tiny`` is the embedded profile's host: the same
  transformers classes (gated-deltanet + gated full attention, 3:1) at toy sizes;
* a local folder holding a Qwen3.5 checkpoint (``config.json`` + safetensors), or
* a Hugging Face repo id already in the local cache (loaded with ``local_files_only=True``).

The text model and the vision tower always come from the same ``Qwen3_5Model``; every base weight
is frozen (``requires_grad=False``). Nothing here branches on tiny vs real beyond the source.
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import torch

from geocond.errors import InputError
from geocond.hashing import sha256_tree
from geocond.model.configuration_backbone import ARCHITECTURES, HOSTS_DIR, BackboneConfig
from geocond.model.delta_rule import install_cpu_kernels
from geocond.model.saved_policy import BackboneIdentity
from geocond.serialization import read_json_file

# BackboneConfig.dtype's names (geocond.model.configuration_backbone.DTYPE_NAMES) as torch dtypes
DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def architecture_dict(name: str) -> dict[str, Any]:
    """The shipped JSON config of architecture ``name`` (see ``ARCHITECTURES``)."""
    if name not in ARCHITECTURES:
        raise InputError(f"unknown backbone architecture {name!r}; shipped: {', '.join(ARCHITECTURES)}")
    text = resources.files("geocond").joinpath(*HOSTS_DIR, ARCHITECTURES[name]).read_text()
    return json.loads(text)


def architecture_config(name: str):
    """``Qwen3_5Config`` of a shipped architecture."""
    from transformers import Qwen3_5Config

    return Qwen3_5Config(**architecture_dict(name))


@dataclass
class Backbone:
    """The frozen ``Qwen3_5Model`` (``.text``: ``Qwen3_5TextModel``, ``.visual``: ``Qwen3_5VisionModel``)."""

    model: Any
    config: Any  # Qwen3_5Config
    source: str
    folder: Path | None  # checkpoint folder (tokenizer / preprocessor files), None for random init
    identity: BackboneIdentity  # what a policy trained on it records (geocond.model.saved_policy)

    @property
    def text(self):
        return self.model.language_model

    @property
    def visual(self):
        return self.model.visual

    @property
    def text_config(self):
        return self.config.text_config

    @property
    def vision_config(self):
        return self.config.vision_config

    @property
    def hidden_size(self) -> int:
        return int(self.config.text_config.hidden_size)

    @property
    def vision_dim(self) -> int:
        """Width of one camera's pooled (pre-merger) vision feature."""
        return int(self.config.vision_config.hidden_size)

    @property
    def is_meta(self) -> bool:
        return next(self.model.parameters()).device.type == "meta"


def _freeze(model) -> None:
    for p in model.parameters():
        p.requires_grad_(False)
    model.eval()


WEIGHT_PATTERNS = ("model.safetensors", "model-*-of-*.safetensors", "pytorch_model.bin", "pytorch_model-*-of-*.bin")


def check_checkpoint_folder(path: Path, source: str) -> None:
    """A checkpoint folder must hold a readable ``config.json`` of a model and its weight files;
    checked here so a bad download gets one message instead of a transformers traceback."""
    where = f"backbone source {source}"
    cfg_path = path / "config.json"
    if not cfg_path.is_file():
        raise InputError(f"{where}: folder has no config.json (expected a Qwen3.5 checkpoint)")
    cfg = read_json_file(cfg_path, "the checkpoint's model config")
    if not isinstance(cfg, dict) or "model_type" not in cfg:
        raise InputError(f"{cfg_path}: field 'model_type' missing; expected a transformers model config")
    for index_name in ("model.safetensors.index.json", "pytorch_model.bin.index.json"):
        index = path / index_name
        if index.is_file():
            try:
                shards = sorted(set(json.loads(index.read_text())["weight_map"].values()))
            except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as err:
                raise InputError(f"{index}: field 'weight_map' unreadable ({err})") from None
            missing = [s for s in shards if not (path / s).is_file()]
            if missing:
                raise InputError(f"{where}: {index_name} lists weight files that are missing: {missing}")
            return
    if not any(any(path.glob(p)) for p in WEIGHT_PATTERNS):
        raise InputError(f"{where}: folder has no weights (expected one of {', '.join(WEIGHT_PATTERNS)} "
                         "or a *.index.json with its shards)")


def _resolve_checkpoint(source: str) -> Path:
    path = Path(source).expanduser()
    if path.is_dir():
        check_checkpoint_folder(path, source)
        return path
    if path.exists():
        raise InputError(f"backbone source {source}: not a folder (expected a checkpoint folder)")
    # A Hugging Face repo id: resolve its snapshot in the local cache only.
    try:
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(source, local_files_only=True))
    except Exception as err:  # noqa: BLE001 - any failure means "not available offline"
        raise InputError(
            f"backbone source {source!r}: not a shipped architecture ({', '.join(ARCHITECTURES)}), not a "
            f"checkpoint folder, and not a repo id in the local Hugging Face cache ({type(err).__name__})"
        ) from None


def load_backbone(cfg: BackboneConfig, meta: bool = False) -> Backbone:
    """Instantiate the frozen host. ``meta=True`` builds a shipped architecture without weights."""
    from transformers import Qwen3_5ForConditionalGeneration, Qwen3_5Model

    install_cpu_kernels()  # the GDN layers' CPU training kernels (geocond.model.delta_rule)

    if cfg.is_architecture:
        config = architecture_config(cfg.source)
        if meta:
            with torch.device("meta"):
                model = Qwen3_5Model._from_config(
                    config, attn_implementation=cfg.attn_implementation, dtype=DTYPES[cfg.dtype]
                )
        else:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(cfg.seed)
                model = Qwen3_5Model._from_config(
                    config, attn_implementation=cfg.attn_implementation, dtype=DTYPES[cfg.dtype]
                )
            if cfg.source not in ("tiny", "qwen3.5-tiny"):
                print(f"geocond: backbone {cfg.source!r} has random weights (architecture only)", file=sys.stderr)
        folder = None
    else:
        if meta:
            raise InputError(f"backbone source {cfg.source!r}: meta builds need a shipped architecture name")
        from safetensors import SafetensorError

        folder = _resolve_checkpoint(cfg.source)
        try:
            full = Qwen3_5ForConditionalGeneration.from_pretrained(
                folder, local_files_only=True, dtype=DTYPES[cfg.dtype], attn_implementation=cfg.attn_implementation
            )
        except (OSError, ValueError, KeyError, RuntimeError, SafetensorError) as err:  # corrupt weights, wrong type
            raise InputError(f"backbone source {cfg.source}: checkpoint folder {folder} could not be loaded "
                             f"as Qwen3.5 ({type(err).__name__}: {str(err).splitlines()[0][:300]})") from None
        model, config = full.model, full.config  # lm_head is tied to the embeddings: not needed
        del full
    _freeze(model)
    return Backbone(model=model, config=config, source=cfg.source, folder=folder,
                    identity=backbone_identity(cfg, folder))


# Which files define a checkpoint folder's host: its config and weights index; without an index
# (one weights file), that file's safetensors header (names, shapes, dtypes, offsets); and the
# note geocond checkpoint writes (architecture, seed).
IDENTITY_FILES = ("config.json", "model.safetensors.index.json", "pytorch_model.bin.index.json",
                  "geocond_random_checkpoint.json")


def backbone_identity(cfg: BackboneConfig, folder: Path | None) -> BackboneIdentity:
    """The host's identity (:class:`geocond.model.saved_policy.BackboneIdentity`): for a shipped
    architecture the hash of its JSON config, for a checkpoint folder that of its identity files."""
    if folder is None:
        files_sha256 = hashlib.sha256(json.dumps(architecture_dict(cfg.source), sort_keys=True).encode()).hexdigest()
    else:
        files = [folder / name for name in IDENTITY_FILES if (folder / name).is_file()]
        h = hashlib.sha256(sha256_tree(folder, files).encode())
        if not any(f.name.endswith(".index.json") for f in files):
            for weights in sorted(folder.glob("*.safetensors")):
                with open(weights, "rb") as fh:
                    header = fh.read(8)
                    h.update(weights.name.encode() + header + fh.read(int.from_bytes(header, "little")))
        files_sha256 = h.hexdigest()
    seed = int(cfg.seed) if folder is None else None  # a checkpoint's weights do not depend on it
    return BackboneIdentity(source=cfg.source, seed=seed, dtype=cfg.dtype, files_sha256=files_sha256)


def gdn_layers(text_model) -> list[tuple[int, Any]]:
    """(layer index, ``Qwen3_5GatedDeltaNet``) for every gated-deltanet layer of a text model."""
    layer_types = text_model.config.layer_types
    return [(i, layer.linear_attn) for i, layer in enumerate(text_model.layers) if layer_types[i] == "linear_attention"]
