"""bench/compare_policies.py: saved policies of the older format and of the current one compare as
identical when their weights, configuration, name and rendering are, and each difference is named.

The results folders are written here by hand (no training): a c0 policy on the host (LoRA, rendering)
and the state MLP, in the old format before and the new one after."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import save_file

ROOT = Path(__file__).resolve().parents[2]
HOST_CONFIG = {"condition": "c0", "chunk": 8, "open_loop_steps": 1, "proprio_dim": 22, "lora_rank": 16, "seed": 0}
MLP_CONFIG = {"condition": "c0", "chunk": 8, "open_loop_steps": 1, "proprio_dim": 22, "hidden": 256, "seed": 0}
RENDERING = {"camera_size": 32, "cameras": ["agentview", "robot0_eye_in_hand"], "shadows": True}
ADAPTER = {"r": 16, "target_modules": ["q_proj", "k_proj", "in_proj_qkv"], "peft_type": "LORA"}


def host_tensors(scale=1.0):
    return {"head.weight": scale * np.arange(6, dtype=np.float32).reshape(2, 3), "input_proj.bias": np.ones(4, np.float32)}


def lora_tensors(scale=1.0):
    return {"base_model.model.layers.0.q_proj.lora_A.weight": scale * np.full((2, 4), 0.5, np.float32)}


def mlp_tensors():
    return {"net.0.weight": np.eye(3, dtype=np.float32)}


def write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1))


def write_lora(folder: Path, target_modules) -> None:
    write_json(folder / "lora/adapter_config.json", {**ADAPTER, "target_modules": target_modules})
    save_file(lora_tensors(), str(folder / "lora/adapter_model.safetensors"))
    (folder / "lora/README.md").write_text("peft's model card\n")


def old_format(results: Path) -> Path:
    host = results / "train/c0/seed0/policy"
    write_json(host / "policy_config.json", {"format": "geocond-policy/1", "policy_config": HOST_CONFIG,
                                             "backbone_source": "tiny", "trainable_parameters": 14})
    save_file(host_tensors(), str(host / "policy.safetensors"))
    write_json(host / "rendering.json", RENDERING)
    write_lora(host, ADAPTER["target_modules"])
    mlp = results / "train/state-abs-mlp/seed0/policy"
    write_json(mlp / "state_mlp_config.json", {"format": "geocond-state-mlp/1", "config": MLP_CONFIG,
                                               "trainable_parameters": 9})
    save_file(mlp_tensors(), str(mlp / "state_mlp.safetensors"))
    write_json(mlp / "state_policy.json", {"format": "geocond-state-policy/1", "policy": "state-abs-mlp",
                                           "state": "absolute", "model": "mlp"})
    return results


def new_format(results: Path) -> Path:
    host = results / "train/c0/seed0/policy"
    write_json(host / "config.json", {"type": "geocond", "policy": "c0", "config": HOST_CONFIG,
                                      "backbone": {"source": "tiny", "seed": 0, "dtype": "float32", "files_sha256": "ab"},
                                      "rendering": RENDERING, "trainable_parameters": 14})
    save_file(host_tensors(), str(host / "model.safetensors"))
    write_lora(host, sorted(ADAPTER["target_modules"]))  # peft's set order then, sorted now
    mlp = results / "train/state-abs-mlp/seed0/policy"
    write_json(mlp / "config.json", {"type": "state_mlp", "policy": "state-abs-mlp", "config": MLP_CONFIG,
                                     "backbone": None, "rendering": None, "trainable_parameters": 9})
    save_file(mlp_tensors(), str(mlp / "model.safetensors"))
    return results


def compare(before: Path, after: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "bench/compare_policies.py"), str(before), str(after)],
                          capture_output=True, text=True)


def edit_json(path: Path, change) -> None:
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


HOST, MLP = "train/c0/seed0/policy", "train/state-abs-mlp/seed0/policy"
CHANGES = {
    "weights": (lambda r: save_file(host_tensors(2.0), str(r / HOST / "model.safetensors")),
                "c0/seed0: weights: tensor head.weight differs"),
    "lora weights": (lambda r: save_file(lora_tensors(2.0), str(r / HOST / "lora/adapter_model.safetensors")),
                     "c0/seed0: lora/adapter_model.safetensors: tensor base_model.model.layers.0.q_proj.lora_A.weight"),
    "adapter config": (lambda r: edit_json(r / HOST / "lora/adapter_config.json", lambda m: m.update(r=8)),
                       "c0/seed0: lora/adapter_config.json differs"),
    "config field": (lambda r: edit_json(r / MLP / "config.json", lambda m: m["config"].update(hidden=128)),
                     "state-abs-mlp/seed0: config:"),
    "policy name": (lambda r: edit_json(r / MLP / "config.json", lambda m: m.update(policy="state-rel-mlp")),
                    "state-abs-mlp/seed0: policy: 'state-abs-mlp' != 'state-rel-mlp'"),
    "rendering": (lambda r: edit_json(r / HOST / "config.json", lambda m: m["rendering"].update(camera_size=64)),
                  "c0/seed0: rendering:"),
    "missing weights": (lambda r: (r / MLP / "model.safetensors").unlink(), "state-abs-mlp/seed0: weights: missing after"),
}


def test_old_and_new_format_folders_of_the_same_policies_are_identical(tmp_path):
    before = old_format(tmp_path / "before")
    for after in (new_format(tmp_path / "after"), old_format(tmp_path / "old-after")):
        proc = compare(before, after)
        assert proc.returncode == 0 and proc.stdout.splitlines()[-1] == "identical", proc.stdout + proc.stderr
        assert proc.stdout.startswith("2 saved policies before, 2 after, 2 compared; 0 difference(s)")


@pytest.mark.parametrize("change", CHANGES)
def test_each_difference_between_the_saved_policies_is_named_and_exits_1(tmp_path, change):
    before, after = old_format(tmp_path / "before"), new_format(tmp_path / "after")
    edit, named = CHANGES[change]
    edit(after)
    proc = compare(before, after)
    assert proc.returncode == 1 and "identical" not in proc.stdout, proc.stdout + proc.stderr
    assert "1 difference(s)" in proc.stdout and f"  {named}" in proc.stdout, proc.stdout
