"""Instruction tokenizers: the checkpoint's own tokenizer, or a byte-level scheme for the tiny host.

Both return left-padded ``(ids (B, L) long, mask (B, L) bool)`` so that the last prefix position is
the last instruction token for every row (the step tokens follow it directly).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch

from geocond.errors import InputError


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


def load_tokenizer(backbone) -> InstructionTokenizer:
    """The tokenizer that belongs to a loaded ``Backbone``: the checkpoint's; for the tiny host the
    shipped one (:data:`geocond.model.checkpoint.TINY_TOKENIZER_DIR`); else byte-level."""
    if backbone.folder is not None:
        return InstructionTokenizer(HFTokenizer(backbone.folder))
    if backbone.source in ("tiny", "qwen3.5-tiny"):
        from importlib import resources

        from geocond.model.checkpoint import TINY_TOKENIZER_DIR

        return InstructionTokenizer(HFTokenizer(resources.files("geocond").joinpath("configs", TINY_TOKENIZER_DIR)))
    return InstructionTokenizer(ByteTokenizer(int(backbone.text_config.vocab_size)))
