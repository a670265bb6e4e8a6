"""``geocond evaluate``: the cells of one saved policy in one or more experiments (main, fit,
frame, layout, knockout), one per task each;
``geocond replay``: one recorded episode re-simulated into a video; ``geocond videos``: the
workflow's selection of videos of some cells (:mod:`geocond.evaluate.videos`)."""

from __future__ import annotations

import argparse

from geocond.settings import add_run_options, seed_value, whole_number_at_least

# counts and sizes: 0 episodes would write an empty cell, -1 would drop the last state
positive_int = whole_number_at_least(1)


def episodes_value(text: str) -> int | None:
    """An argparse type for one experiment's --episodes: a positive whole number, or ``all``."""
    return None if text == "all" else positive_int(text)


def register(subparsers) -> None:
    p = subparsers.add_parser("evaluate", help="closed-loop rollouts of one saved policy on one or more tasks "
                                               "(one cell per experiment and task)")
    p.add_argument("--experiment", nargs="+", required=True,
                   help="main | fit | frame | layout | knockout (geocond.experiments); several share the host's "
                        "and each task's simulator start-up")
    p.add_argument("--policy", required=True, help="a saved policy folder (geocond train's OUT/policy)")
    p.add_argument("--task", type=int, nargs="+", required=True,
                   help="one or more tasks, one cell each (the workflow: one per job); a cell's records are "
                        "the same whichever tasks share its run")
    p.add_argument("--seed", type=seed_value, required=True, help="the policy's training seed (also seeds the simulator)")
    p.add_argument("--variants", nargs="+", default=[],
                   help="the variant values (angles, shifts in cm, knockout modes) of the one --experiment that has them")
    p.add_argument("--episodes", type=episodes_value, nargs="+", default=None,
                   help="only the first N initial states (required by frame); with several --experiment, one "
                        "value each (N or all), same order")
    add_run_options(p, ("backbone", "sim"), "episode records (.jsonl), one file per --experiment and --task: "
                    "the first experiment's per task, then the next's", manifest="split manifest (initial states)",
                    several_outs=True)
    p.set_defaults(func=run)

    from geocond.evaluate.videos import DEFAULT_SIZE

    r = subparsers.add_parser(
        "replay", help="re-simulate one recorded episode from its stored actions into a video",
        description="Re-simulates one episode of RECORDS (a cell's .jsonl, or a folder of them) from the "
                    "actions stored beside it (<cell>.traj.npz) and renders it: both cameras side by side, "
                    "with the step, the stage reached so far and the gripper command on every frame. "
                    "Checks that the replay reproduces the record's success, stages and poses. Exit status: "
                    "0 it reproduces the record; 1 it does not (the video is written either way); 2 a usage "
                    "or input/output error (bad arguments, unreadable records, an --out that cannot be written).")
    r.add_argument("records", metavar="RECORDS", help="a cell's .jsonl file, or a folder of them")
    which = r.add_mutually_exclusive_group(required=True)
    which.add_argument("--episode", metavar="KEY",
                       help="FIELD=VALUE[,FIELD=VALUE...] over experiment, condition, seed, task, episode and "
                            "the variant (angle_deg, shift_cm, knockout), e.g. episode=3,angle_deg=90; "
                            "a bare number N is episode=N")
    which.add_argument("--list", action="store_true", help="print the key of every episode and stop")
    r.add_argument("--out", metavar="FILE.mp4", help="the video to write (required with --episode)")
    r.add_argument("--size", type=positive_int, default=DEFAULT_SIZE, help=f"pixels per camera (default {DEFAULT_SIZE})")
    r.add_argument("--frame-every", type=positive_int, default=1,
                   help="render one frame every N control steps (the video plays in real time at 20/N fps)")
    r.set_defaults(func=run_replay)

    v = subparsers.add_parser(
        "videos", help="videos of the first episode of every variant of some cells (the workflow's selection)")
    v.add_argument("cells", nargs="+", metavar="CELL", help="cells' .jsonl files (trajectories beside them)")
    v.add_argument("--out", required=True, metavar="DIR", help="folder for <policy>/seed<S>/task<T>/<variant>/"
                                                              "episode<N>-<outcome>.mp4 and .html pages")
    v.add_argument("--size", type=positive_int, default=DEFAULT_SIZE, help=f"pixels per camera (default {DEFAULT_SIZE})")
    v.add_argument("--frame-every", type=positive_int, default=1, help="one frame every N control steps")
    v.set_defaults(func=run_videos)


def run_replay(args: argparse.Namespace) -> int:
    from geocond.errors import InputError
    from geocond.evaluate.replay import episode_key, load_episode
    from geocond.evaluate.videos import render_video
    from geocond.records import load_records

    if args.list:
        for rec in load_records([args.records]):
            print(f"{episode_key(rec)}\t{'success' if rec.success else 'failure'}\t{rec.steps} steps")
        return 0
    if not args.out:
        raise InputError("replay --episode: --out FILE.mp4 is required")
    out = writable_file(args.out, "replay --out")
    rec, traj = load_episode(args.records, args.episode)
    try:
        found = render_video(rec, traj, out, args.size, args.frame_every)
    except OSError as err:  # the disk filled, the folder went away, ffmpeg's pipe broke
        raise InputError(f"replay --out {out}: cannot write the video ({type(err).__name__}: {err})") from None
    return 1 if found["check"] else 0


def writable_file(path, option: str):
    """``path`` as a file the command may write: not a folder, in a folder it can create and write."""
    import os

    from geocond.errors import InputError
    from geocond.files import output_file

    path = output_file(path, option)
    if not os.access(path.parent, os.W_OK):
        raise InputError(f"{option} {path}: the folder {path.parent} is not writable")
    return path


def run_videos(args: argparse.Namespace) -> int:
    from geocond.evaluate.videos import cell_videos

    pages = cell_videos(args.cells, args.out, args.size, args.frame_every)
    print(f"[videos] {len(pages)} videos in {args.out}")
    return 0


def experiment_runs(args: argparse.Namespace) -> list:
    """One :class:`~geocond.evaluate.rollout.ExperimentRun` per ``--experiment``: its --episodes
    value, the --variants if it has a variant field, and its share of the --out files."""
    from geocond.errors import InputError
    from geocond.evaluate.rollout import ExperimentRun
    from geocond.experiments import get_experiment

    names, n_tasks = args.experiment, len(args.task)
    episodes = args.episodes if args.episodes is not None else [None] * len(names)
    if len(episodes) != len(names):
        raise InputError(f"evaluate --episodes {' '.join('all' if e is None else str(e) for e in episodes)}: "
                         f"expected one value per --experiment ({len(names)}: {' '.join(names)})")
    if len(args.out) != len(names) * n_tasks:
        raise InputError(f"evaluate: {len(names)} --experiment x {n_tasks} --task values but {len(args.out)} "
                         "--out files (one per experiment and task: the first experiment's per task, then the next's)")
    with_variants = [n for n in names if get_experiment(n).variant_field is not None]
    if len(with_variants) > 1:
        raise InputError(f"evaluate --experiment {' '.join(names)}: {' and '.join(with_variants)} both take "
                         "--variants; evaluate them in separate runs")
    return [ExperimentRun(name, tuple(args.variants) if name in with_variants or not with_variants else (), n,
                          tuple(args.out[i * n_tasks:(i + 1) * n_tasks]))
            for i, (name, n) in enumerate(zip(names, episodes))]


def run(args: argparse.Namespace) -> int:
    from geocond.evaluate.rollout import evaluate_saved_policy
    from geocond.settings import resolve_device, run_settings

    settings = run_settings(args)
    evaluate_saved_policy(experiment_runs(args), args.policy, args.manifest, args.task, args.seed, settings,
                          resolve_device(args.device))
    return 0
