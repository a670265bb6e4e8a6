"""bench/bench_cell_jobs.py's verdict: the same cells written two ways are identical only when every
record line matches byte for byte but its wall time, and every trajectory array exactly."""

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

from bench_shared_job import compare_cells  # noqa: E402

from geocond.evaluate.trajectory_files import Trajectory, trajectory_path, write_trajectories  # noqa: E402


def write_cell(folder: Path, name: str, records: list[dict], actions: np.ndarray) -> None:
    path = folder / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    steps = len(actions)
    traj = Trajectory(actions=actions.astype(np.float32), poses=np.zeros((steps + 1, 21), np.float32),
                      gripper=np.zeros((steps + 1, 2), np.float32))
    write_trajectories(trajectory_path(path), [(("main", "c0", 0, 0, r["episode"], None), traj) for r in records])


def record(episode: int, wall_s: float, dist: float = 0.25) -> dict:
    return {"experiment": "main", "condition": "c0", "seed": 0, "task": 0, "episode": episode, "success": False,
            "steps": 3, "min_ee_obj_dist": dist, "wall_s": wall_s}


def test_cells_that_differ_only_in_wall_time_are_identical_and_any_other_difference_is_named(tmp_path):
    actions = np.arange(21, dtype=np.float32).reshape(3, 7) / 7
    a, b = tmp_path / "a", tmp_path / "b"
    for folder, wall in ((a, 1.5), (b, 12.25)):
        write_cell(folder, "main/task0.jsonl", [record(3, wall), record(5, wall + 1)], actions)
        write_cell(folder, "fit/task0.jsonl", [record(0, wall)], actions)
    assert compare_cells(a, b) == (3, [])

    write_cell(b, "fit/task0.jsonl", [record(0, 2.0, dist=0.25000000000000006)], actions)  # one ulp
    nudged = actions.copy()
    nudged[2, 6] = np.nextafter(nudged[2, 6], np.float32(1))
    write_cell(b, "main/task0.jsonl", [record(3, 2.0), record(5, 3.0)], nudged)
    write_cell(b, "main/task8.jsonl", [record(3, 2.0)], actions)
    n, problems = compare_cells(a, b)
    assert n == 3 and problems == [f"only under {b}: main/task8.jsonl", "fit/task0.jsonl: record lines differ",
                                   "main/task0.jsonl: trajectories differ"]
