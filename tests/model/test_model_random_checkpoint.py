"""`geocond checkpoint`: a random-weight checkpoint folder that loads through the download path."""

import json

import pytest
import torch

from geocond.cli import main as cli_main
from geocond.model.backbone import architecture_dict, load_backbone
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.tokenizer import HFTokenizer, load_tokenizer

torch.set_num_threads(1)
pytest.importorskip("libero")  # the tokenizer is trained on LIBERO's instructions


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ckpt") / "qwen3.5-tiny-random"
    assert cli_main(["checkpoint", "--arch", "tiny", "--dtype", "float32", "--out", str(folder)]) == 0
    return folder


def test_checkpoint_has_the_download_layout_and_the_shipped_config(checkpoint):
    for name in ("config.json", "model.safetensors", "tokenizer.json", "tokenizer_config.json",
                 "preprocessor_config.json"):
        assert (checkpoint / name).is_file(), name
    saved, shipped = json.loads((checkpoint / "config.json").read_text()), architecture_dict("tiny")
    for section in ("text_config", "vision_config"):
        for key, value in shipped[section].items():
            assert saved[section][key] == value, f"{section}.{key}"
    assert json.loads((checkpoint / "tokenizer_config.json").read_text())["tokenizer_class"] == "Qwen3_5Tokenizer"


def test_checkpoint_loads_through_from_pretrained_and_autotokenizer(checkpoint):
    from transformers import Qwen3_5Tokenizer

    from geocond.sim.env import task_info

    backbone = load_backbone(BackboneConfig(str(checkpoint)))
    assert backbone.folder == checkpoint and backbone.hidden_size == 64
    tok = load_tokenizer(backbone)
    assert isinstance(tok.impl, HFTokenizer) and isinstance(tok.impl.tok, Qwen3_5Tokenizer)
    vocab = int(backbone.text_config.vocab_size)
    assert tok.impl.vocab_size <= vocab
    spatial = [task_info(t)["instruction"] for t in range(10)]  # what the rollouts feed the policy
    ids, mask = tok.encode(spatial)
    assert int(ids.max()) < vocab and bool(mask.any(dim=1).all())
    for row, m, text in zip(ids, mask, spatial):
        assert tok.impl.tok.decode(row[m].tolist()) == text  # byte-level: nothing is lost
        assert int(m.sum()) < len(text) // 2  # merges learned: far fewer ids than bytes


def test_checkpoint_command_refuses_an_existing_folder(checkpoint, capsys):
    assert cli_main(["checkpoint", "--arch", "tiny", "--out", str(checkpoint)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_tokenizer_vocabulary_stays_within_the_limit():
    from geocond.errors import InputError
    from geocond.model.tokenizer import train_tokenizer

    tok = train_tokenizer(["pick up the black bowl and place it on the plate"] * 3, 270)
    assert len(tok) <= 270
    with pytest.raises(InputError, match="vocab_size 100"):
        train_tokenizer(["x"], 100)
