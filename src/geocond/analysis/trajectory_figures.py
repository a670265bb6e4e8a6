"""Trajectory figures: where the end effector went, seen from above (world x-y, metres).

Drawn from the trajectories stored beside the records (:mod:`geocond.evaluate.trajectory_files`), one
registry entry per experiment (:data:`TRAJECTORY_FIGURES`):

* ``main``: one figure per (condition, task) with every seed's held-out episodes: the EE path
  (successes solid green, failures dashed red), where it started (triangle), where the gripper was
  first commanded closed (cross), and the object's (circle) and goal's (square) start positions;
* ``frame``: one grid, a row per state policy and a column per relabeling angle, every panel on the
  same axes; each non-zero angle's panel also shows that policy's 0-degree paths in grey. The
  physical scene is the same at every angle, so a policy invariant to the relabeling draws the
  grey path again and one that reads absolute coordinates draws another.

No simulator, no torch: matplotlib's Agg backend, PNG files.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Callable

import numpy as np

from geocond.errors import InputError
from geocond.evaluate.trajectory_files import trajectory_of
from geocond.files import output_folder, write_with
from geocond.geometry import POSE
from geocond.names import check_names
from geocond.records import key_str, load_records

SUCCESS = {"color": "tab:green", "linestyle": "-", "linewidth": 1.6}
FAILURE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.2}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _xy(traj, body: str) -> np.ndarray:
    return traj.poses[:, POSE.pos(body)][:, :2].astype(np.float64)


def first_close(traj) -> int | None:
    """Index of the observation after the first close command (gripper > 0), or None."""
    closed = np.flatnonzero(traj.actions[:, 6] > 0)
    return int(closed[0]) + 1 if len(closed) else None


def draw_episodes(ax, episodes, grey=()) -> None:
    """EE paths of ``episodes`` [(record, trajectory)] over ``grey`` ones (reference paths)."""
    for _, traj in grey:
        if len(traj.poses):
            xy = _xy(traj, "ee")
            ax.plot(xy[:, 0], xy[:, 1], color="0.75", linewidth=2.4, zorder=1)
    for rec, traj in episodes:
        if not len(traj.poses):
            continue  # failed before its first observation: nothing to draw
        style = SUCCESS if rec.success else FAILURE
        xy = _xy(traj, "ee")
        ax.plot(xy[:, 0], xy[:, 1], zorder=3, **style)
        ax.plot(*xy[0], marker="^", color=style["color"], markersize=6, zorder=4)
        if (t := first_close(traj)) is not None:
            ax.plot(*xy[t], marker="x", color=style["color"], markersize=8, markeredgewidth=2, zorder=4)
        ax.plot(*_xy(traj, "obj")[0], marker="o", markerfacecolor="none", markeredgecolor="black",
                markersize=9, zorder=5)
        ax.plot(*_xy(traj, "goal")[0], marker="s", markerfacecolor="none", markeredgecolor="tab:blue",
                markersize=9, zorder=5)
    ax.grid(alpha=0.3)


def square_limits(ax, episodes, margin_m: float = 0.03) -> None:
    """Equal x and y scales around every EE path and start position of ``episodes``."""
    pts = [np.concatenate([_xy(t, "ee"), _xy(t, "obj")[:1], _xy(t, "goal")[:1]]) for _, t in episodes if len(t.poses)]
    if not pts:
        return
    pts = np.concatenate(pts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, max(hi - lo) / 2 + margin_m
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_aspect("equal", adjustable="box")


def _legend(fig) -> None:
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], label="success", **SUCCESS),
        Line2D([], [], label="failure", **FAILURE),
        Line2D([], [], marker="^", color="0.3", linestyle="none", label="EE start"),
        Line2D([], [], marker="x", color="0.3", markeredgewidth=2, linestyle="none", label="first close command"),
        Line2D([], [], marker="o", markerfacecolor="none", markeredgecolor="black", linestyle="none",
               label="object start"),
        Line2D([], [], marker="s", markerfacecolor="none", markeredgecolor="tab:blue", linestyle="none",
               label="goal start"),
    ]
    # below the axes; savefig's tight bounding box takes it in
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=3, fontsize="small",
               frameon=False)


def _count(episodes) -> str:
    return f"{sum(r.success for r, _ in episodes)}/{len(episodes)} successes"


def main_figures(episodes, out_dir: Path) -> list[Path]:
    """One figure per (condition, task) of the main experiment."""
    plt = _pyplot()
    groups = defaultdict(list)
    for rec, traj in episodes:
        groups[(rec.condition, rec.task)].append((rec, traj))
    paths = []
    for (condition, task), group in sorted(groups.items()):
        seeds = sorted({r.seed for r, _ in group})
        fig, ax = plt.subplots(figsize=(5.0, 4.8), layout="constrained")
        draw_episodes(ax, group)
        square_limits(ax, group)
        ax.set(xlabel="world x (m)", ylabel="world y (m)",
               title=f"{condition}, task {task}: {_count(group)}\n(seed{'s' if len(seeds) > 1 else ''} "
                     f"{', '.join(map(str, seeds))}; "
                     "EE paths seen from above)")
        _legend(fig)
        path = out_dir / f"{condition}_task{task}.png"
        write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight"))
        plt.close(fig)
        paths.append(path)
    return paths


def frame_panels(episodes) -> list[list[tuple]]:
    """The frame grid: a row per state policy, a column per angle; each panel
    ``(policy, angle, its episodes, the grey reference episodes: the policy's at 0 degrees)``."""
    policies = list(dict.fromkeys(r.condition for r, _ in episodes))
    angles = sorted({r.level for r, _ in episodes})
    cell = defaultdict(list)
    for rec, traj in episodes:
        cell[(rec.condition, rec.level)].append((rec, traj))
    reference = 0 if 0 in angles else None
    return [[(policy, angle, cell[(policy, angle)],
              cell[(policy, reference)] if reference is not None and angle != reference else [])
             for angle in angles] for policy in policies]


def frame_figure(episodes, out_dir: Path) -> list[Path]:
    """The frame diagnostic's grid (:func:`frame_panels`), every panel on the same axes."""
    plt = _pyplot()
    panels = frame_panels(episodes)
    rows, cols = len(panels), len(panels[0])
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.3 * rows + 0.6), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")
    for i, row in enumerate(panels):
        for j, (policy, angle, group, grey) in enumerate(row):
            ax = axes[i][j]
            draw_episodes(ax, group, grey)
            square_limits(ax, episodes)  # one scale for every panel
            ax.set_title(f"{policy}, {key_str(angle)}\u00b0: {_count(group)}", fontsize="medium")
            if i == rows - 1:
                ax.set_xlabel("world x (m)")
            if j == 0:
                ax.set_ylabel("world y (m)")
    fig.suptitle("Frame diagnostic: EE paths in the world frame (grey: the same policy at 0\u00b0)")
    _legend(fig)
    path = out_dir / "frame.png"
    write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight"))
    plt.close(fig)
    return [path]


TRAJECTORY_FIGURES: dict[str, Callable[[list, Path], list[Path]]] = {"main": main_figures, "frame": frame_figure}


def trajectory_figures(paths, out_dir) -> list[Path]:
    """The figures of every experiment in the records of ``paths`` (.jsonl files or folders)."""
    records = load_records(paths)
    check_names(records)  # names become file names: registered ones only, nothing outside out_dir
    by_experiment = defaultdict(list)
    cache: dict = {}
    for rec in records:
        by_experiment[rec.experiment].append((rec, trajectory_of(rec, cache)))
    unknown = sorted(set(by_experiment) - set(TRAJECTORY_FIGURES))
    if unknown:
        raise InputError(f"{', '.join(map(str, paths))}: records of {unknown} have no trajectory figure; "
                         f"expected experiments {', '.join(TRAJECTORY_FIGURES)}")
    out_dir = output_folder(out_dir)
    return [p for exp, episodes in by_experiment.items() for p in TRAJECTORY_FIGURES[exp](episodes, out_dir)]
