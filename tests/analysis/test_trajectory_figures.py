"""Trajectory figures from stored trajectories, without the simulator: cells written by hand (records
and their ``.traj.npz``), with EE paths that are straight lines to known end points."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg", force=True)

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from fixtures.trajectories import line, rec, write_cell
from geocond.analysis.trajectory_figures import draw_episodes, first_close, frame_panels, trajectory_figures  # noqa: E402
from geocond.errors import InputError  # noqa: E402
from geocond.evaluate.trajectory_files import trajectory_path  # noqa: E402
from geocond.records import load_records  # noqa: E402


@pytest.fixture
def cells(tmp_path):
    for seed in (0, 1):
        write_cell(tmp_path / f"eval/main/c0/seed{seed}/task0.jsonl",
                   [rec("main", "c0", seed, 0, 3, True), rec("main", "c0", seed, 0, 5, False)],
                   [line((0.0, 0.1), close_at=6), line((0.3, -0.1))])
    write_cell(tmp_path / "eval/main/f0/seed0/task4.jsonl", [rec("main", "f0", 0, 4, 1, False)], [line((0.2, 0.2))])
    for policy in ("state-abs", "state-rel"):
        write_cell(tmp_path / f"eval/frame/{policy}/seed0/task0.jsonl",
                   [rec("frame", policy, 0, 0, 2, True, level=a) for a in (0, 90)],
                   [line((0.0, 0.1)), line((0.0, 0.1) if policy == "state-rel" else (-0.1, 0.3))])
    return tmp_path


def test_one_figure_per_condition_and_task_and_one_frame_grid(cells, tmp_path):
    paths = trajectory_figures([cells / "eval/main", cells / "eval/frame"], tmp_path / "out")
    assert sorted(p.name for p in paths) == ["c0_task0.png", "f0_task4.png", "frame.png"]
    for p in paths:
        image = plt.imread(p)
        assert image.shape[0] > 300 and image.shape[1] > 300 and image[..., :3].std() > 0.05


def test_successes_and_failures_are_drawn_differently_with_the_start_positions(cells):
    records = load_records([cells / "eval/main/c0/seed0/task0.jsonl"])
    trajectories = [line((0.0, 0.1), close_at=6), line((0.3, -0.1))]
    fig, ax = plt.subplots()
    draw_episodes(ax, list(zip(records, trajectories)))
    paths = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 1]
    assert [(ln.get_linestyle(), ln.get_color()) for ln in paths] == [("-", "tab:green"), ("--", "tab:red")]
    np.testing.assert_allclose(paths[1].get_xydata()[-1], (0.3, -0.1), atol=1e-6)
    markers = [(ln.get_marker(), tuple(np.round(ln.get_xydata()[0], 3))) for ln in ax.get_lines()
               if len(ln.get_xdata()) == 1]
    assert ("o", (0.0, 0.1)) in markers and ("s", (0.1, 0.2)) in markers  # object and goal starts
    assert ("x", tuple(np.round(trajectories[0].poses[7, :2].astype(float), 3))) in markers  # after the first close command
    assert first_close(trajectories[1]) is None
    plt.close(fig)


def test_the_frame_grid_shows_each_policy_at_zero_degrees_in_grey_beside_every_angle(cells):
    episodes = [(r, None) for r in load_records([cells / "eval/frame"])]
    panels = [[(policy, angle, [(r.condition, r.level) for r, _ in group], [(r.condition, r.level) for r, _ in grey])
               for policy, angle, group, grey in row] for row in frame_panels(episodes)]
    assert panels == [
        [("state-abs", 0, [("state-abs", 0)], []), ("state-abs", 90, [("state-abs", 90)], [("state-abs", 0)])],
        [("state-rel", 0, [("state-rel", 0)], []), ("state-rel", 90, [("state-rel", 90)], [("state-rel", 0)])],
    ]


def test_records_without_trajectories_or_without_a_figure_are_clear_errors(cells, tmp_path):
    trajectory_path(cells / "eval/main/f0/seed0/task4.jsonl").unlink()
    with pytest.raises(InputError, match="no trajectories beside .*task4.jsonl"):
        trajectory_figures([cells / "eval/main"], tmp_path / "out")
    write_cell(tmp_path / "eval/layout/c0/seed0/task0.jsonl", [rec("layout", "c0", 0, 0, 1, False, level=5)],
               [line((0.0, 0.0))])
    with pytest.raises(InputError, match=r"records of \['layout'\] have no trajectory figure"):
        trajectory_figures([tmp_path / "eval/layout"], tmp_path / "out")
