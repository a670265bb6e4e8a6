"""The checks on the code, each with a planted fault it must find.

The library's layers (pyproject.toml's import-linter contracts): no module imports from a layer
above its own, not even inside a function; the shared concepts and the configurations import no
torch or simulator; no package has an import cycle. A planted upward import fails the check.

ruff (pinned in requirements.txt, settings in pyproject.toml [tool.ruff]) finds nothing in the
Python of src/, tests/ and bench/; a planted undefined name and imports out of order are found."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    return subprocess.run([str(LINT_IMPORTS), "--config", str(root / "pyproject.toml"), "--no-cache"],
                          cwd=root, env=env, capture_output=True, text=True)


def test_the_library_keeps_its_layers_and_has_no_import_cycle():
    result = lint_imports(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


@pytest.mark.parametrize("module, planted, broken", [
    ("records.py", "from geocond.evaluate import rollout", "geocond layers"),
    ("features.py", "import torch", "import no torch"),
    ("model/configuration_base.py", "from geocond.model import backbone", "import no torch"),
])
def test_an_import_planted_inside_a_function_breaks_a_contract(tmp_path, module, planted, broken):
    shutil.copytree(ROOT / "src" / "geocond", tmp_path / "src" / "geocond",
                    ignore=shutil.ignore_patterns("__pycache__", "hosts"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / "src" / "geocond" / module
    target.write_text(target.read_text() + f"\n\ndef _planted():\n    {planted}\n")
    result = lint_imports(tmp_path)
    assert result.returncode != 0
    assert broken in result.stdout.replace("\n", " ") and "BROKEN" in result.stdout


ROOT = Path(__file__).resolve().parents[1]
RUFF = Path(sys.executable).parent / "ruff"


def ruff_check(*paths, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([str(RUFF), "check", "--no-cache", *map(str, paths)], cwd=cwd, capture_output=True, text=True)


def test_the_python_of_the_library_tests_and_benches_is_ruff_clean():
    result = ruff_check("src", "tests", "bench")
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize("planted, rule", [
    ("def f():\n    return undefined_name\n", "F821"),  # an undefined name
    ("import sys\nimport json\n\nprint(json, sys)\n", "I001"),  # imports out of order
])
def test_ruff_finds_a_fault_planted_in_a_module(tmp_path, planted, rule):
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "planted.py").write_text(planted)
    result = ruff_check("src", cwd=tmp_path)
    assert result.returncode != 0 and rule in result.stdout
