"""``geocond evaluate`` refuses cells whose records would misdescribe the saved policy or the
experiment, before it loads a host or starts a simulator: a seed other than the policy's, a
knockout of a policy without a gate, variants that are not finite numbers or that repeat."""

from __future__ import annotations

import pytest

from geocond.cli import main as cli_main
from geocond.model.configuration_backbone import BackboneConfig
from geocond.model.factory import create_policy, save_policy
from geocond.policies import get_policy


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A saved c0 policy (seed 0) and a saved state-rel policy (seed 3)."""
    root = tmp_path_factory.mktemp("saved")
    c0 = create_policy(get_policy("c0"), BackboneConfig("tiny"), 0, {}, {"proprio_dim": 8, "vision_dim": 32})
    c0.rendering = {"camera_size": 32}
    save_policy(c0, root / "c0")
    save_policy(create_policy(get_policy("state-rel"), BackboneConfig("tiny"), 3, {}, {}), root / "state-rel")
    return root


def evaluate(policy, tmp_path, experiment="main", seed="0", variants=()):
    args = ["evaluate", "--experiment", experiment, "--policy", str(policy), "--task", "0", "--seed", seed,
            "--manifest", str(tmp_path / "no-manifest.json"), "--out", str(tmp_path / "cell.jsonl")]
    return cli_main(args + (["--variants", *variants] if variants else []))


def test_a_seed_other_than_the_policys_is_refused_naming_the_policys_seed(saved, tmp_path, capsys):
    assert evaluate(saved / "state-rel", tmp_path, "frame", seed="5", variants=["0"]) == 2
    err = capsys.readouterr().err
    assert "--seed 5" in err and "trained with seed 3 (field 'config.seed')" in err and "expected --seed 3" in err
    assert not (tmp_path / "cell.jsonl").exists()


@pytest.mark.parametrize("policy", ["c0", "state-rel"])
def test_a_knockout_of_a_policy_without_a_gate_is_refused_at_the_command(saved, tmp_path, capsys, policy):
    seed = "3" if policy == "state-rel" else "0"
    assert evaluate(saved / policy, tmp_path, "knockout", seed=seed, variants=["zero"]) == 2
    err = capsys.readouterr().err
    assert f"policy {policy!r}" in err and "has no gate adapter to knock out" in err and "f0, f0-shuffled, b1" in err


@pytest.mark.parametrize("variants, message", [
    (["0", "abc"], "angle_deg 'abc': expected a number"),
    (["0", "nan"], "angle_deg 'nan': expected a finite number"),
    (["inf"], "angle_deg 'inf': expected a finite number"),
    (["0", "0.0", "45"], "[0] repeated; expected each angle_deg once"),
])
def test_variants_that_are_not_finite_numbers_or_repeat_are_refused(saved, tmp_path, capsys, variants, message):
    assert evaluate(saved / "state-rel", tmp_path, "frame", seed="3", variants=variants) == 2
    assert f"evaluate --variants: {message}" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def below_a_file(tmp):
    (tmp / "a-file").write_text("x")
    return tmp / "a-file" / "video.mp4"


@pytest.mark.parametrize("make_out", [lambda tmp: tmp, below_a_file], ids=["a folder", "below a file"])
def test_replay_into_an_out_it_cannot_write_exits_2_not_1_naming_the_path(tmp_path, capsys, make_out):
    out = make_out(tmp_path)
    assert cli_main(["replay", str(tmp_path / "no-records.jsonl"), "--episode", "0", "--out", str(out)]) == 2
    assert f"replay --out {out}:" in capsys.readouterr().err
