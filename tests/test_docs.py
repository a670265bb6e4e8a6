"""docs/design.md, "Choices the paper leaves open", lists the training recipe the paper is silent on,
each setting with its config key: every key named there is in the workflow's schema and its value is
the code's default."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import yaml

from geocond.model.configuration_geocond import GeocondConfig
from geocond.train.configuration import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
DEFAULTS = {"train": TrainConfig, "policy": GeocondConfig}
# what the paper leaves open and docs/design.md must list with its key
REQUIRED = {"train.weight_decay", "train.warmup_steps", "train.grad_clip", "train.prev_action_noise_std",
            "train.event_weight", "train.event_tau", "policy.lora_alpha", "policy.lora_dropout"}


def recipe_bullet() -> str:
    text = (ROOT / "docs" / "design.md").read_text()
    choices = text[text.index("## Choices the paper leaves open"):]
    start = choices.index("- **The training recipe where the paper is silent.**")
    end = choices.index("\n- **", start + 1)
    return choices[start:end]


def test_design_doc_lists_the_training_recipe_with_the_config_key_and_default_of_each_setting():
    bullet = recipe_bullet()
    named = dict(re.findall(r"`((?:train|policy)\.\w+): ([0-9.]+)`", bullet))
    assert REQUIRED <= set(named), sorted(REQUIRED - set(named))
    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())["definitions"]
    for key, value in named.items():
        section, name = key.split(".")
        assert name in schema[section]["properties"], f"{key}: not a key of the config schema"
        default = {f.name: f.default for f in dataclasses.fields(DEFAULTS[section])}[name]
        assert float(value) == float(default), f"{key}: docs/design.md says {value}, the code's default is {default}"
    for words in ("AdamW", "cosine", "not config keys", "not a config key", "arm's six motion channels"):
        assert words in bullet, words


def test_design_doc_profile_values_of_the_recipe_are_the_default_profiles():
    bullet = recipe_bullet()
    config = yaml.safe_load((ROOT / "config/config.yaml").read_text())["train"]
    assert f"`train.lr: 0.0003` (the default profile: {config['lr']})" in bullet
    assert f"`train.warmup_steps: 100` (the default profile: {config['warmup_steps']})" in bullet
    paper = yaml.safe_load((ROOT / "config/paper.yaml").read_text())["train"]
    assert (paper["lr"], paper["warmup_steps"]) == (TrainConfig.lr, TrainConfig.warmup_steps)
