import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WORKFLOW_PATHS = ("Snakefile", "workflow/", "config/", "profiles/", "requirements")


def copy_workflow(parent: Path) -> Path:
    """A copy of the tracked workflow files under ``parent``, so no earlier results/ changes the plan."""
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    dest = parent / "wf"
    for rel in files:
        if rel.startswith(WORKFLOW_PATHS):
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, dest / rel)
    return dest


@pytest.fixture
def workdir(tmp_path):
    return copy_workflow(tmp_path)
