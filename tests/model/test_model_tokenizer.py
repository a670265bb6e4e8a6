import json

import pytest
import torch

from geocond.model.backbone import load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.tokenizer import ByteTokenizer, InstructionTokenizer, load_tokenizer

torch.set_num_threads(1)

INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


def test_byte_tokenizer_left_pads():
    tok = InstructionTokenizer(ByteTokenizer(512))
    ids, mask = tok.encode(["ab", "put the bowl"])
    assert ids.shape == mask.shape == (2, 13)
    assert ids.dtype == torch.long and int(ids.max()) < 512
    assert ids[0, -3:].tolist() == [ByteTokenizer.BOS, 3 + ord("a"), 3 + ord("b")]
    assert mask[0].sum() == 3 and not mask[0, 0] and mask[1].all()
    assert (ids[0, :10] == ByteTokenizer.PAD).all()


def test_tiny_host_tokenizer_encodes_an_instruction_in_few_ids_below_the_vision_specials():
    backbone = load_backbone(BackboneConfig("tiny"))
    tok = load_tokenizer(backbone)
    ids, mask = tok.encode([INSTRUCTION, "place it"])
    assert ids.shape[1] <= 20 < len(INSTRUCTION)  # words, not bytes
    assert int(ids.max()) < backbone.config.image_token_id == 509
    assert int(ids.max()) < backbone.config.vision_start_token_id == 507
    assert mask[0].all() and not mask[1, 0] and mask[1, -1]  # left-padded


@pytest.mark.sim
def test_shipped_tiny_tokenizer_is_the_one_trained_on_the_libero_instructions(tmp_path):
    from importlib import resources

    from geocond.model.configuration_backbone import HOSTS_DIR
    from geocond.model.tokenizer import TINY_TOKENIZER_DIR, write_tiny_tokenizer

    shipped = resources.files("geocond").joinpath(*HOSTS_DIR, TINY_TOKENIZER_DIR)
    written = write_tiny_tokenizer(tmp_path / "tok")
    for name in ("tokenizer.json", "tokenizer_config.json"):
        assert json.loads((written / name).read_text()) == json.loads(shipped.joinpath(name).read_text()), name
