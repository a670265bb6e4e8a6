import torch

from geocond.model.backbone import BackboneConfig, load_backbone
from geocond.model.tokenizer import ByteTokenizer, load_tokenizer

torch.set_num_threads(1)


def test_byte_tokenizer_left_pads_into_the_tiny_vocab():
    tok = load_tokenizer(load_backbone(BackboneConfig("tiny")))
    ids, mask = tok.encode(["ab", "put the bowl"])
    assert ids.shape == mask.shape == (2, 13)
    assert ids.dtype == torch.long and int(ids.max()) < 512
    assert ids[0, -3:].tolist() == [ByteTokenizer.BOS, 3 + ord("a"), 3 + ord("b")]
    assert mask[0].sum() == 3 and not mask[0, 0] and mask[1].all()
    assert (ids[0, :10] == ByteTokenizer.PAD).all()
