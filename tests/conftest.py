from pathlib import Path

import pytest

from fixtures.workflow_copy import copy_workflow as copy_tracked_workflow

ROOT = Path(__file__).resolve().parents[1]


def copy_workflow(parent: Path) -> Path:
    """A copy of the tracked workflow files under ``parent``, so no earlier results/ changes the plan."""
    return copy_tracked_workflow(parent / "wf")


@pytest.fixture
def workdir(tmp_path):
    return copy_workflow(tmp_path)
