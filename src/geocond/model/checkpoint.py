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
import os
import shutil
import sys
from pathlib import Path

from geocond.errors import GeocondError, InputError

# Qwen's chat specials; training gives them the first ids.
SPECIAL_TOKENS = ("<|endoftext|>", "<|im_start|>", "<|im_end|>")
LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")
DEFAULT_TOKENIZER_VOCAB = 4096


def instruction_corpus() -> list[str]:
    """Every LIBERO suite's instructions (LIBERO-Spatial's first), each once: the BDDL files'
    ``language_instruction`` (what the simulator, and so the policy, reads) and the benchmark's
    task language (worded differently: "pick up the black bowl ..." vs "pick the akita black bowl ...")."""
    from geocond.sim.libero_setup import ensure_libero

    ensure_libero()
    import contextlib
    import io

    from libero.libero import benchmark
    from libero.libero.envs import bddl_utils

    texts: list[str] = []
    with contextlib.redirect_stdout(io.StringIO()):  # LIBERO prints its task orders
        suites = benchmark.get_benchmark_dict()
        for name in LIBERO_SUITES:
            bench = suites[name]()
            for i in range(bench.n_tasks):
                bddl = bench.get_task_bddl_file_path(i)
                texts += [bddl_utils.get_problem_info(bddl)["language_instruction"], bench.get_task(i).language]
    return list(dict.fromkeys(texts))


def train_tokenizer(texts: list[str], vocab_size: int):
    """A byte-level BPE trained on ``texts`` with Qwen3.5's normaliser and pre-tokenizer, as a
    transformers ``Qwen3_5Tokenizer`` (pad = eos = ``<|endoftext|>``, no BOS, as Qwen's). Its
    vocabulary has at most ``vocab_size`` entries; training stops earlier when no pair is left."""
    from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, trainers
    from transformers import Qwen3_5Tokenizer

    minimum = len(SPECIAL_TOKENS) + 256
    if vocab_size < minimum:
        raise InputError(f"tokenizer: vocab_size {vocab_size} < {minimum} (256 bytes + {len(SPECIAL_TOKENS)} specials)")
    if not texts:
        raise InputError("tokenizer: no training text")
    reference = Qwen3_5Tokenizer()  # its pipeline, so the trained vocabulary tokenizes the same way there
    tok = Tokenizer(models.BPE(unk_token=None, continuing_subword_prefix="", end_of_word_suffix="",
                               fuse_unk=False, byte_fallback=False))
    tok.normalizer = normalizers.NFC()
    tok.pre_tokenizer = reference.backend_tokenizer.pre_tokenizer
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=list(SPECIAL_TOKENS),
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(texts, trainer=trainer)
    state = json.loads(tok.to_str())["model"]
    merges = [tuple(m.split(" ", 1)) if isinstance(m, str) else tuple(m) for m in state["merges"]]
    return Qwen3_5Tokenizer(vocab=state["vocab"], merges=merges, additional_special_tokens=list(SPECIAL_TOKENS[1:]))


# The tiny host's shipped tokenizer (geocond/configs/TINY_TOKENIZER_DIR): the same BPE, trained on
# the same corpus, below the tiny config's first vision special id (507), so an instruction is
# 14-19 tokens instead of 64-90 bytes and the policy's sequence is mostly its own step tokens.
TINY_TOKENIZER_DIR = "qwen3.5-tiny-tokenizer"
TINY_TOKENIZER_VOCAB = 507


def write_tiny_tokenizer(out) -> Path:
    """Write the tiny host's tokenizer files to ``out`` (how the shipped folder was made:
    ``python -c "from geocond.model.checkpoint import write_tiny_tokenizer as w; w('src/geocond/configs/qwen3.5-tiny-tokenizer')"``)."""
    tokenizer = train_tokenizer(instruction_corpus(), TINY_TOKENIZER_VOCAB)
    tokenizer.save_pretrained(out)
    return Path(out)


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

    from geocond.model.backbone import ARCHITECTURES, DTYPES, architecture_config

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
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            model = Qwen3_5ForConditionalGeneration._from_config(config, dtype=DTYPES[dtype])
        model.save_pretrained(tmp)
        del model
        tokenizer.save_pretrained(tmp)
        (tmp / "preprocessor_config.json").write_text(
            json.dumps(image_processor_config(config.vision_config), indent=2) + "\n")
        (tmp / "geocond_random_checkpoint.json").write_text(json.dumps(
            {"architecture": architecture, "seed": int(seed), "dtype": dtype,
             "tokenizer": f"byte-level BPE, {len(tokenizer)} ids, trained on the instructions of {', '.join(LIBERO_SUITES)}",
             "note": "random weights: the architecture only"}, indent=1) + "\n")
        os.replace(tmp, out)
    except OSError as err:
        raise GeocondError(f"checkpoint {out}: {err}") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    print(f"checkpoint: {architecture} with random weights (seed {seed}, {dtype}), tokenizer of "
          f"{len(tokenizer)} ids -> {out}", file=log, flush=True)
    return out
