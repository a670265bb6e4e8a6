"""What a training run trusts in its output folder: a planted checkpoint runs no code (its JSON is
read first, its tensors only with ``weights_only=True``), and a second ``geocond train`` on the same
folder stops at once."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from fixtures.locks import held_by_another_process
from geocond.cli import main as cli_main
from geocond.contracts import TrainingEpisode
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.factory import create_policy
from geocond.policies import get_policy
from geocond.train.configuration import TrainConfig
from geocond.train.loop import train_policy
from geocond.train.resume import CHECKPOINT_FILE, CHECKPOINT_META_FILE, training_lock

CFG = TrainConfig(steps=4, batch_size=2, lr=1e-3, warmup_steps=1, log_every=2, checkpoint_every=2)


class Planted:
    """A pickle that, when unpickled with code, writes a file (what an attacker's os.system would do)."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (_touch, (self.marker,))


def _touch(path):
    open(path, "w").close()


def episodes():
    rng = np.random.default_rng(0)
    return [TrainingEpisode(f"task0/demo_{i}", 0, "pick up the black bowl", rng.uniform(-1, 1, (12, 7)).astype(np.float32),
                            rng.normal(size=(12, 22)).astype(np.float32), np.zeros((12, 0), np.float32), {},
                            np.ones(12, bool)) for i in range(2)]


def train(workdir, log, stop_after=None):
    loaded = create_policy(get_policy("state-abs-mlp"), BackboneConfig("tiny"), 0, {"open_loop_steps": 1}, {})
    return train_policy(loaded.model, episodes(), loaded.tokenizer, CFG, 0, workdir, log=log, stop_after=stop_after)


def plant(path, marker):
    path.write_bytes(pickle.dumps({"fingerprint": None, "payload": Planted(marker)}))


def test_a_planted_pickle_checkpoint_without_its_json_runs_no_code_and_the_run_starts_fresh(tmp_path):
    marker = tmp_path / "executed"
    (tmp_path / "w").mkdir()
    plant(tmp_path / "w" / CHECKPOINT_FILE, marker)
    messages = []
    result = train(tmp_path / "w", messages.append)
    assert not marker.exists()
    assert result.summary["steps"] == CFG.steps and any("starting fresh" in m for m in messages), messages


def test_a_planted_pickle_behind_a_forged_matching_json_is_not_unpickled(tmp_path):
    marker = tmp_path / "executed"
    train(tmp_path / "w", lambda s: None, stop_after=2)  # a genuine checkpoint and its JSON
    meta_path = tmp_path / "w" / CHECKPOINT_META_FILE
    plant(tmp_path / "w" / CHECKPOINT_FILE, marker)
    from geocond.hashing import sha256_file

    meta = json.loads(meta_path.read_text())
    meta["tensors_sha256"] = sha256_file(tmp_path / "w" / CHECKPOINT_FILE)  # the forgery matches the file
    meta_path.write_text(json.dumps(meta))
    messages = []
    result = train(tmp_path / "w", messages.append)
    assert not marker.exists()
    assert any("unreadable as tensors" in m for m in messages), messages
    assert result.summary["steps"] == CFG.steps


def test_a_genuine_checkpoint_still_resumes(tmp_path):
    train(tmp_path / "w", lambda s: None, stop_after=2)
    messages = []
    train(tmp_path / "w", messages.append)
    assert any("resumed from" in m and "at step 2/4" in m for m in messages), messages


def test_a_second_geocond_train_on_the_same_out_stops_at_once(tmp_path, capsys):
    out = tmp_path / "run"
    with held_by_another_process("from geocond.train.resume import training_lock", "training_lock(sys.argv[1])", out):
        assert cli_main(["train", "--policy", "c0", "--seed", "0", "--manifest", "no-manifest.json",
                         "--cache", "no-cache.h5", "--out", str(out)]) == 2
        assert "locked by another geocond train writing the same --out" in capsys.readouterr().err
        with pytest.raises(Exception, match="locked"):
            with training_lock(out):
                pass
