"""A local checkpoint folder of a shipped architecture with random weights, laid out as a download.

``write_random_checkpoint("qwen3.5-0.8b", out)`` writes what the paper profile's
``backbone.source`` expects of a downloaded Qwen3.5 checkpoint, so that the real loading path runs
(``Qwen3_5ForConditionalGeneration.from_pretrained``, ``AutoTokenizer``):

* ``config.json`` (+ ``generation_config.json``): the shipped configuration
  (:func:`geocond.model.backbone.architecture_config`), unchanged;
* ``model.safetensors`` (sharded with an index when large): random weights from ``seed`` in
  ``dtype``, the tied ``lm_head`` included as transformers saves it;
* ``tokenizer.json`` + ``tokenizer_config.json``: a byte-level BPE with Qwen3.5's pre-tokenizer
  (:func:`train_tokenizer`), trained on every LIBERO suite's language instructions, saved as
  transformers' ``Qwen3_5Tokenizer`` (the class ``AutoTokenizer`` picks for a ``qwen3_5`` config),
  with ids below the config's ``vocab_size``;
* ``preprocessor_config.json``: Qwen3-VL's image processor settings (patch 16, merge 2, temporal
  patch 2, mean = std = 0.5), which :class:`geocond.model.vision.VisionEncoder` reads.

Nothing is downloaded; the weights mean nothing. The folder is written beside ``out`` and renamed
into place, so a killed run leaves no half folder that would look like a checkpoint.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from geocond.errors import GeocondError, InputError
from geocond.files import replacing_folder, write_text
from geocond.model.backbone import DTYPES, architecture_config
from geocond.model.configuration_backbone import ARCHITECTURES
from geocond.model.tokenizer import LIBERO_SUITES, instruction_corpus, train_tokenizer

DEFAULT_TOKENIZER_VOCAB = 4096

def image_processor_config(vision_config) -> dict:
    """Qwen3-VL's image processor settings for this vision tower (what a download carries)."""
    patch, merge = int(vision_config.patch_size), int(vision_config.spatial_merge_size)
    return {
        "image_processor_type": "Qwen2VLImageProcessor",
        "do_resize": True, "do_rescale": True, "rescale_factor": 1 / 255, "do_normalize": True,
        "image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5], "do_convert_rgb": True,
        "patch_size": patch, "temporal_patch_size": int(vision_config.temporal_patch_size),
        "merge_size": merge, "size": {"shortest_edge": 65536, "longest_edge": 16777216},
    }


def write_random_checkpoint(architecture: str, out, seed: int = 0, dtype: str = "bfloat16",
                            tokenizer_vocab: int = DEFAULT_TOKENIZER_VOCAB, log=None) -> Path:
    """Write the checkpoint folder described in the module docstring; returns ``out``."""
    import torch
    from transformers import Qwen3_5ForConditionalGeneration

    log = log or sys.stderr
    if architecture not in ARCHITECTURES:
        raise InputError(f"--arch {architecture!r}: expected a shipped architecture ({', '.join(ARCHITECTURES)})")
    if dtype not in DTYPES:
        raise InputError(f"--dtype {dtype!r}: expected one of {sorted(DTYPES)}")
    out = Path(out)
    if out.exists():
        raise InputError(f"--out {out}: already exists (remove it first; a checkpoint is not overwritten)")
    config = architecture_config(architecture)
    vocab_limit = int(config.text_config.vocab_size)
    tokenizer = train_tokenizer(instruction_corpus(), min(int(tokenizer_vocab), vocab_limit))
    if len(tokenizer) > vocab_limit:
        raise GeocondError(f"tokenizer: {len(tokenizer)} ids exceed the config's vocab_size {vocab_limit}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with replacing_folder(out) as tmp:  # a fresh folder beside ``out``, renamed to it when complete
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(seed))
                model = Qwen3_5ForConditionalGeneration._from_config(config, dtype=DTYPES[dtype])
            model.save_pretrained(tmp)
            del model
            tokenizer.save_pretrained(tmp)
            write_text(tmp / "preprocessor_config.json",
                       json.dumps(image_processor_config(config.vision_config), indent=2) + "\n")
            write_text(tmp / "geocond_random_checkpoint.json", json.dumps(
                {"architecture": architecture, "seed": int(seed), "dtype": dtype,
                 "tokenizer": f"byte-level BPE, {len(tokenizer)} ids, trained on the instructions of {', '.join(LIBERO_SUITES)}",
                 "note": "random weights: the architecture only"}, indent=1) + "\n")
    except OSError as err:
        raise GeocondError(f"checkpoint {out}: {err}") from None
    print(f"checkpoint: {architecture} with random weights (seed {seed}, {dtype}), tokenizer of "
          f"{len(tokenizer)} ids -> {out}", file=log, flush=True)
    return out
