"""ruff (pinned in requirements.txt, settings in pyproject.toml [tool.ruff]) finds nothing in the
Python of src/, tests/ and bench/; a planted undefined name and imports out of order are found."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUFF = Path(sys.executable).parent / "ruff"


def ruff_check(*paths, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([str(RUFF), "check", "--no-cache", *map(str, paths)], cwd=cwd, capture_output=True, text=True)


def test_the_python_of_the_library_tests_and_benches_is_ruff_clean():
    result = ruff_check("src", "tests", "bench")
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_finds_an_undefined_name_planted_in_a_module(tmp_path):
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "planted.py").write_text("def f():\n    return undefined_name\n")
    result = ruff_check("src", cwd=tmp_path)
    assert result.returncode != 0 and "F821" in result.stdout


def test_ruff_finds_imports_out_of_order(tmp_path):
    (tmp_path / "pyproject.toml").write_text((ROOT / "pyproject.toml").read_text())
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "planted.py").write_text("import sys\nimport json\n\nprint(json, sys)\n")
    result = ruff_check("src", cwd=tmp_path)
    assert result.returncode != 0 and "I001" in result.stdout
