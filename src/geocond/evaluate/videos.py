"""Videos of recorded episodes, and which episodes of a cell the workflow films.

A video is a replay (:mod:`geocond.evaluate.replay`) rendered with both cameras side by side
(agentview left, wrist right, ``size`` px each) over a caption band that shows the step, the last
stage reached so far and the gripper command of the action just executed. Frames are encoded as
H.264 MP4 (yuv420p, playable in browsers) by imageio's FFmpeg plugin, with the ffmpeg binary of the
``imageio-ffmpeg`` wheel; text is drawn with Pillow. One frame is rendered every ``frame_every``
control steps and the video plays at 20 / frame_every fps: real time (control runs at 20 Hz).

For the report each video also gets an HTML page that embeds it (Snakemake's report shows HTML,
not MP4) with the episode's outcome, the replay check and the command that replays it.

The workflow films, in each cell it selects (:data:`geocond.workflow_config.VIDEO_SELECTIONS`),
the first episode of every variant value (:func:`first_of_each_variant`; the records' order: the
first initial state).
"""

from __future__ import annotations

import base64
import html
import json
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from geocond.errors import InputError
from geocond.evaluate.replay import episode_key, final_object_deviation, position_deviation, replay_differences, replay_episode, replay_sim_config
from geocond.evaluate.trajectory_files import records_file, trajectory_of
from geocond.files import make_folders, output_folder, replacing, write_text
from geocond.names import check_names
from geocond.records import key_str, load_records
from geocond.sim.env import LiberoTaskEnv
from geocond.stages import STAGES

CONTROL_HZ = 20
DEFAULT_SIZE = 256


# ---- which episodes of a cell ------------------------------------------------------------------
def variant_label(rec) -> str:
    """``none`` (main), ``angle90``, ``shift5cm``, ``knockout-zero``: a file-name-safe variant."""
    if rec.variant_field is None:
        return "none"
    unit = {"angle_deg": ("angle", ""), "shift_cm": ("shift", "cm")}.get(rec.variant_field, (rec.variant_field + "-", ""))
    return f"{unit[0]}{key_str(rec.level)}{unit[1]}"


def first_of_each_variant(records) -> list:
    """The first record of every variant value, in the records' order."""
    seen, out = set(), []
    for rec in records:
        if rec.level not in seen:
            seen.add(rec.level)
            out.append(rec)
    return out


def video_name(rec) -> str:
    """``<policy>/seed<S>/task<T>/<variant>/episode<N>-<success|failure>`` (without extension)."""
    outcome = "success" if rec.success else "failure"
    return f"{rec.condition}/seed{rec.seed}/task{rec.task}/{variant_label(rec)}/episode{rec.episode}-{outcome}"


# ---- frames -------------------------------------------------------------------------------------
def _font(px: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=px)


def band_height(size: int) -> int:
    font = max(10, size // 18)
    h = 2 * font + 14
    return h + (h % 2)


def compose_frame(frame, size: int, title: str) -> np.ndarray:
    """Both cameras side by side over a two-line caption band: ``title``, then step, stage, gripper."""
    from PIL import Image, ImageDraw

    cams = [frame.images[k] for k in ("agentview", "wrist") if k in frame.images]
    if len(cams) != 2:
        raise InputError(f"replay frame: expected the agentview and wrist images, got {sorted(frame.images)}")
    band = band_height(size)
    canvas = Image.new("RGB", (2 * size, size + band), (24, 24, 24))
    for i, img in enumerate(cams):
        canvas.paste(Image.fromarray(np.ascontiguousarray(img)), (i * size, 0))
    draw = ImageDraw.Draw(canvas)
    px = max(10, size // 18)
    font = _font(px)
    small = _font(max(8, px - 2))
    for i, name in enumerate(("agentview", "wrist")):
        draw.text((i * size + 4, 3), name, fill=(255, 255, 255), font=small, stroke_width=1, stroke_fill=(0, 0, 0))
    draw.text((6, size + 4), title, fill=(230, 230, 230), font=font)
    y = size + 8 + px
    step = f"step {frame.step}/{frame.steps}"
    stage = f"stage: {frame.stage or 'none'}"
    if frame.gripper is None:
        grip, colour = "gripper: -", (200, 200, 200)
    elif frame.gripper > 0:
        grip, colour = "gripper: close", (255, 140, 60)
    elif frame.gripper < 0:
        grip, colour = "gripper: open", (120, 220, 120)
    else:
        grip, colour = "gripper: hold", (200, 200, 200)
    x = 6
    for text, fill in ((step, (230, 230, 230)), (stage, (140, 190, 255) if frame.stage else (200, 200, 200)),
                       (grip, colour)):
        draw.text((x, y), text, fill=fill, font=font)
        x += int(draw.textlength(text, font=font)) + px
    return np.asarray(canvas)


class VideoWriter:
    """H.264 MP4 through imageio's FFmpeg plugin (the imageio-ffmpeg wheel's binary)."""

    def __init__(self, path: Path, fps: float):
        import imageio.v2 as imageio

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = imageio.get_writer(self.path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                          pixelformat="yuv420p", quality=5, macro_block_size=2,
                                          ffmpeg_log_level="error", output_params=["-movflags", "+faststart"])
        self.frames = 0

    def append(self, image: np.ndarray) -> None:
        self._writer.append_data(image)
        self.frames += 1

    def close(self) -> None:
        self._writer.close()


def check_size(size: int) -> int:
    if size < 32 or size % 2:
        raise InputError(f"--size {size}: expected an even number of pixels >= 32 (H.264 needs even sizes)")
    return size


def render_video(rec, traj, out: Path, size: int = DEFAULT_SIZE, frame_every: int = 1, env=None,
                 log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True)) -> dict:
    """Replay ``rec`` and write its video to ``out``; returns what the replay found (``check``:
    the differences from the record, empty when it reproduces it; ``frames``; ``deviation_m``)."""
    check_size(size)
    if frame_every < 1:
        raise InputError(f"--frame-every {frame_every}: expected a whole number >= 1")
    started = time.perf_counter()
    cfg = replay_sim_config(rec, size)
    own = env is None
    env = LiberoTaskEnv(rec.task, cfg) if own else env
    title = (f"{rec.condition} seed {rec.seed} task {rec.task} episode {rec.episode}"
             + (f"  {rec.variant_field} {rec.level}" if rec.variant_field else "")
             + f"  ({'success' if rec.success else 'failure'})")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with replacing(out) as tmp:  # ffmpeg writes a fresh file beside ``out``, renamed to it when complete
        writer = VideoWriter(tmp, CONTROL_HZ / frame_every)
        try:
            result = replay_episode(env, rec, traj, on_frame=lambda f: writer.append(compose_frame(f, size, title)),
                                    frame_every=frame_every)
        finally:
            writer.close()
            if own:
                env.close()
    problems = replay_differences(rec, traj, result)
    same_shape = result.trajectory.poses.shape == traj.poses.shape
    found = {"key": episode_key(rec), "frames": writer.frames, "fps": CONTROL_HZ / frame_every,
             "deviation_m": position_deviation(traj, result.trajectory) if same_shape else None,
             "final_object_deviation_m": final_object_deviation(traj, result.trajectory) if same_shape else None,
             "check": problems, "wall_s": round(time.perf_counter() - started, 2)}
    log(f"[replay] {found['key']}: {writer.frames} frames in {found['wall_s']:.1f} s -> {out}; "
        + ("reproduces the record" if not problems else "DIFFERS from the record: " + "; ".join(problems))
        + (f" (max position deviation {found['deviation_m']:.3g} m)" if found["deviation_m"] is not None else ""))
    return found


# ---- the report's pages -------------------------------------------------------------------------
def video_page(rec, video: Path, found: dict, records_path: Path) -> str:
    """A self-contained HTML page embedding ``video`` with the episode's outcome and replay check."""
    data = base64.b64encode(Path(video).read_bytes()).decode()
    reached = [s for s in STAGES if rec.stage(s)]
    variant = f", {rec.variant_field} {rec.level}" if rec.variant_field else ""
    rows = [
        ("outcome", ("success" if rec.success else "failure") + f" in {rec.steps} steps"
         + (f" (error: {rec.error})" if rec.error else "")),
        ("stages reached", ", ".join(reached) or "none"),
        ("min EE-object distance", "-" if rec.min_ee_obj_dist is None else f"{rec.min_ee_obj_dist:.4f} m"),
        ("replay check", "reproduces the record's success, stages and poses"
         + (f" (max position deviation {found['deviation_m']:.3g} m)" if found.get("deviation_m") is not None else "")
         if not found["check"] else "differs: " + "; ".join(found["check"])),
        ("video", f"{found['frames']} frames at {found['fps']:g} fps (real time), agentview | wrist"),
        ("replay it", f"geocond replay {records_path} --episode {found['key']} --out episode.mp4"),
    ]
    table = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    heading = html.escape(f"{rec.experiment}: {rec.condition} seed {rec.seed}, task {rec.task}, "
                          f"episode {rec.episode}{variant}")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>" + heading + "</title>"
            "<style>body{font-family:sans-serif;margin:12px}th{text-align:left;padding-right:12px;"
            "vertical-align:top}td{font-family:monospace}</style></head><body>"
            f"<h3>{heading}</h3>"
            "<video controls autoplay muted loop playsinline preload=\"auto\" style=\"max-width:100%\">"
            f"<source type=\"video/mp4\" src=\"data:video/mp4;base64,{data}\"></video>"
            f"<table>{table}</table></body></html>\n")


def cell_videos(cell_files: list, out_dir, size: int = DEFAULT_SIZE, frame_every: int = 1,
                log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True)) -> list[Path]:
    """The workflow's videos of some cells: the first episode of every variant of each cell, as
    ``out_dir/<video_name>.mp4`` and its page ``.html``; one simulator per task."""
    check_size(size)
    out_dir = Path(out_dir)
    chosen = []
    for f in cell_files:
        records = load_records([f])
        check_names(records)  # names become file names: registered ones only, nothing outside out_dir
        chosen += first_of_each_variant(records)
    pages, envs, summary = [], {}, []
    cache: dict = {}
    output_folder(out_dir)
    try:
        for rec in chosen:
            cfg = replay_sim_config(rec, size)
            key = (rec.task, cfg)
            if key not in envs:
                envs[key] = LiberoTaskEnv(rec.task, cfg)
            video = out_dir / (video_name(rec) + ".mp4")
            make_folders(out_dir, video.parent.relative_to(out_dir))  # none of them a link out of out_dir
            found = render_video(rec, trajectory_of(rec, cache), video, size, frame_every, env=envs[key], log=log)
            page = video.with_suffix(".html")
            write_text(page, video_page(rec, video, found, records_file(rec)))
            pages.append(page)
            summary.append({"video": str(video.relative_to(out_dir)), **found})
    finally:
        for env in envs.values():
            env.close()
    write_text(out_dir / "videos.json", json.dumps(summary, indent=1) + "\n")
    bad = [s for s in summary if s["check"]]
    if bad:
        raise InputError(f"{out_dir}: {len(bad)} replay(s) differ from their records (videos written): "
                         + "; ".join(f"{s['key']}: {', '.join(s['check'])}" for s in bad))
    return pages
