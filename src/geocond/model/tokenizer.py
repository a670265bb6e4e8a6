"""Instruction tokenizers: the checkpoint's own, the tiny host's shipped BPE, or a byte-level scheme,
and the recipe that trains a BPE on LIBERO's instructions (the tiny host's, and ``geocond checkpoint``'s).

Both return left-padded ``(ids (B, L) long, mask (B, L) bool)`` so that the last prefix position is
the last instruction token for every row (the step tokens follow it directly).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Sequence

import torch

from geocond.errors import InputError
from geocond.files import replacing_folder
from geocond.model.configuration_backbone import HOSTS_DIR
from geocond.sim.libero_setup import ensure_libero


class ByteTokenizer:
    """Offline, dependency-free tokenizer for random-init hosts: UTF-8 bytes shifted past 3 specials.

    id 0 = pad, 1 = bos (prepended), 2 = eos (unused), byte b -> 3 + b. Needs a vocab of >= 259.
    """

    PAD, BOS, EOS, OFFSET = 0, 1, 2, 3

    def __init__(self, vocab_size: int):
        if vocab_size < self.OFFSET + 256:
            raise InputError(f"byte tokenizer: vocab_size {vocab_size} < {self.OFFSET + 256}")
        self.vocab_size = vocab_size
        self.pad_token_id = self.PAD

    def ids(self, text: str) -> list[int]:
        return [self.BOS] + [self.OFFSET + b for b in text.encode("utf-8")]


class HFTokenizer:
    """The checkpoint's tokenizer (AutoTokenizer, ``local_files_only``)."""

    def __init__(self, folder):
        from transformers import AutoTokenizer

        expected = "tokenizer.json, or vocab.json with merges.txt"
        folder = Path(folder)
        has_files = (folder / "tokenizer.json").is_file() or (
            (folder / "vocab.json").is_file() and (folder / "merges.txt").is_file())
        if not has_files:
            # transformers would build an empty tokenizer here, and every instruction would vanish
            raise InputError(f"checkpoint folder {folder}: no tokenizer files (expected {expected})")
        try:
            self.tok = AutoTokenizer.from_pretrained(folder, local_files_only=True)
        except (OSError, ValueError, TypeError, KeyError) as err:
            raise InputError(f"checkpoint folder {folder}: the tokenizer does not load offline "
                             f"({type(err).__name__}: {str(err).splitlines()[0][:200] if str(err) else ''})") from None
        pad = self.tok.pad_token_id
        if pad is None:
            pad = self.tok.eos_token_id if self.tok.eos_token_id is not None else 0
        self.pad_token_id = int(pad)
        self.vocab_size = len(self.tok)

    def ids(self, text: str) -> list[int]:
        return list(self.tok(text, add_special_tokens=True)["input_ids"])


class InstructionTokenizer:
    """``encode(texts) -> (ids, mask)``, left-padded."""

    def __init__(self, impl):
        self.impl = impl

    @property
    def pad_token_id(self) -> int:
        return self.impl.pad_token_id

    def encode(self, texts: Sequence[str] | str) -> tuple[torch.Tensor, torch.Tensor]:
        if isinstance(texts, str):
            texts = [texts]
        rows = [self.impl.ids(t) for t in texts]
        if any(len(r) == 0 for r in rows):
            raise InputError("instruction tokenizer: an instruction encoded to zero tokens")
        length = max(len(r) for r in rows)
        ids = torch.full((len(rows), length), self.pad_token_id, dtype=torch.long)
        mask = torch.zeros((len(rows), length), dtype=torch.bool)
        for i, r in enumerate(rows):
            ids[i, length - len(r):] = torch.tensor(r, dtype=torch.long)
            mask[i, length - len(r):] = True
        return ids, mask


# Qwen's chat specials; training gives them the first ids.
SPECIAL_TOKENS = ("<|endoftext|>", "<|im_start|>", "<|im_end|>")
LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90")


def instruction_corpus() -> list[str]:
    """Every LIBERO suite's instructions (LIBERO-Spatial's first), each once: the BDDL files'
    ``language_instruction`` (what the simulator, and so the policy, reads) and the benchmark's
    task language (worded differently: "pick up the black bowl ..." vs "pick the akita black bowl ...")."""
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


# The tiny host's shipped tokenizer (geocond/model/hosts/TINY_TOKENIZER_DIR): the same BPE, trained on
# the same corpus, below the tiny config's first vision special id (507), so an instruction is
# 14-19 tokens instead of 64-90 bytes and the policy's sequence is mostly its own step tokens.
TINY_TOKENIZER_DIR = "qwen3.5-tiny-tokenizer"
TINY_TOKENIZER_VOCAB = 507


def write_tiny_tokenizer(out) -> Path:
    """Write the tiny host's tokenizer files to ``out`` (how the shipped folder was made:
    ``python -c "from geocond.model.tokenizer import write_tiny_tokenizer as w; w('src/geocond/model/hosts/qwen3.5-tiny-tokenizer')"``)."""
    tokenizer = train_tokenizer(instruction_corpus(), TINY_TOKENIZER_VOCAB)
    with replacing_folder(out) as fresh:
        tokenizer.save_pretrained(fresh)
    return Path(out)


def load_tokenizer(backbone) -> InstructionTokenizer:
    """The tokenizer that belongs to a loaded ``Backbone``: the checkpoint's; for the tiny host the
    shipped one (:data:`TINY_TOKENIZER_DIR`); else byte-level."""
    if backbone.folder is not None:
        return InstructionTokenizer(HFTokenizer(backbone.folder))
    if backbone.source in ("tiny", "qwen3.5-tiny"):
        return InstructionTokenizer(HFTokenizer(resources.files("geocond").joinpath(*HOSTS_DIR, TINY_TOKENIZER_DIR)))
    return InstructionTokenizer(ByteTokenizer(int(backbone.text_config.vocab_size)))
