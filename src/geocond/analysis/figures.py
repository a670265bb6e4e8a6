"""The two rollout figures (Fig. 3 stage rates; Fig. 2 frame diagnostic), drawn from the summary
with matplotlib's Agg backend into ``.pdf`` and ``.png``."""

from __future__ import annotations

from pathlib import Path

from geocond.files import write_with
from geocond.stages import STAGES


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out_dir: Path, name: str) -> list[Path]:
    paths = []
    for ext in ("pdf", "png"):
        p = out_dir / f"{name}.{ext}"
        # no creation date in the PDF, so reruns on the same records give the same bytes
        meta = {"CreationDate": None} if ext == "pdf" else None
        write_with(p, lambda tmp: fig.savefig(tmp, dpi=150, bbox_inches="tight", metadata=meta))
        paths.append(p)
    return paths


def _grouped_bars(ax, groups: list[str], series: dict[str, list[float]], ylabel: str) -> None:
    n = max(len(series), 1)
    width = 0.8 / n
    for i, (label, values) in enumerate(series.items()):
        xs = [g + (i - (n - 1) / 2) * width for g in range(len(groups))]
        ax.bar(xs, values, width=width, label=label)
    ax.set_xticks(range(len(groups)))
    ax.set_xticklabels(groups, rotation=20, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)


def stages_figure(summary: dict, out_dir: Path) -> list[Path]:
    """Stage rates per condition (main experiment), grouped bars; [] without main records."""
    main = summary["main"]
    if not main:
        return []
    plt = _pyplot()
    conds = list(main["conditions"])
    series = {s: [main["conditions"][c]["stages_pct"][s] for c in conds] for s in STAGES}
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(conds) + 1.5), 3.2))
    _grouped_bars(ax, conds, series, "episodes (%)")
    n = {main["conditions"][c]["n"] for c in conds}
    ax.set_title("Stage rates, main experiment" + (f" ({n.pop()} episodes per condition)" if len(n) == 1 else ""))
    ax.legend(ncol=len(STAGES), fontsize="small", loc="upper right")
    paths = _save(fig, out_dir, "stages")
    plt.close(fig)
    return paths


def pooled_nonzero_stages(by_angle: dict) -> dict[str, float] | None:
    """Stage rates (%) pooled over the non-zero angles of one condition; None if there are none."""
    groups = [g for a, g in by_angle.items() if float(a) != 0.0]
    n = sum(g["n"] for g in groups)
    if not n:
        return None
    return {s: sum(g["stages_pct"][s] * g["n"] for g in groups) / n for s in STAGES}


def frame_figure(summary: dict, out_dir: Path) -> list[Path]:
    """(a) success by angle, (b) mean min EE-object distance by angle, (c) stage rates pooled over
    non-zero angles; [] without frame records."""
    frame = summary["frame"]
    if not frame:
        return []
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
    for cond, by in frame.items():
        angles = [float(a) for a in by]
        axes[0].plot(angles, [g["rate_pct"] for g in by.values()], marker="o", label=cond)
        axes[1].plot(angles, [g["mean_min_dist_m"] for g in by.values()], marker="o", label=cond)
    all_angles = sorted({float(a) for by in frame.values() for a in by})
    for ax in axes[:2]:
        ax.set_xticks(all_angles)
    axes[0].set(title="(a) success", xlabel="relabeling angle (deg)", ylabel="success (%)", ylim=(0, 105))
    axes[1].set(title="(b) mean min EE\u2013object distance", xlabel="relabeling angle (deg)",
                ylabel="distance (m)")
    axes[1].set_ylim(bottom=0)
    pooled = {c: pooled_nonzero_stages(by) for c, by in frame.items()}
    pooled = {c: v for c, v in pooled.items() if v is not None}
    if pooled:
        series = {s: [pooled[c][s] for c in pooled] for s in STAGES}
        _grouped_bars(axes[2], list(pooled), series, "episodes (%)")
        axes[2].legend(fontsize="small")
    else:
        axes[2].text(0.5, 0.5, "no non-zero angles", ha="center", va="center", transform=axes[2].transAxes)
    axes[2].set_title("(c) stages, non-zero angles pooled")
    for ax in axes[:2]:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.tight_layout()
    paths = _save(fig, out_dir, "frame")
    plt.close(fig)
    return paths


def make_figures(summary: dict, out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    return stages_figure(summary, out_dir) + frame_figure(summary, out_dir)
