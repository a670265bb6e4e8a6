import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from bench_parallel import copy_workflow as _copy_tracked_workflow  # noqa: E402  (one copy of the rule)


def copy_workflow(parent: Path) -> Path:
    """A copy of the tracked workflow files under ``parent``, so no earlier results/ changes the plan."""
    return _copy_tracked_workflow(parent / "wf")


@pytest.fixture
def workdir(tmp_path):
    return copy_workflow(tmp_path)
