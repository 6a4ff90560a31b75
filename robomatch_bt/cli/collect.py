"""``robomatch collect``: record scripted-expert demonstrations in simulation as episode files.

Every attempt is a fresh seeded layout; the expert's subtask boundaries become the episodes'
subtask marks; only successful rollouts are kept, and the summary says how many failed.

With ``--prefix-skills DIR --subtask NAME`` the demonstrations are of one subtask, started where a
tree of DIR's trained skills for the earlier subtasks hands over (each run until its own checker
says done): the start states a skill meets inside the whole task, which the expert's own prefix
only approximates. Those skills' steps are marked as policy steps, so training never imitates them.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from robomatch_bt.cli._skill_flags import add_prefix_argument, prefix_loaders
from robomatch_bt.cli._sweep import add_sweep_arguments

EPILOG = """examples:
  robomatch collect --task clean_trash --episodes 5 --out data/clean_trash
  robomatch collect --task transfer_cube --episodes 50 --out data/cube --cameras cam_high --image-size 240x320
  robomatch collect --task clean_trash --episodes 20 --out data/ct --compress jpeg --lerobot data/ct_lerobot
  robomatch collect --task transfer_cube --episodes 160 --out data/cube --image-size 240x320 --compress jpeg --workers 2
  robomatch collect --task transfer_cube --episodes 1000 --out /shared/cube --ray auto
  robomatch collect --task transfer_cube --episodes 100 --out data/handover_from_tree --image-size 240x320 \
      --compress jpeg --prefix-skills trained --subtask handover_cube --seed 9000
"""


def parse_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size must look like HxW (e.g. 480x640), got {text!r}") from None
    if not (0 < h <= 480 and 0 < w <= 640):
        raise argparse.ArgumentTypeError(f"image size must be at most 480x640, got {text!r}")
    return h, w


def parse_cameras(text: str) -> tuple[str, ...]:
    from hardware.interface import CAMERA_NAMES

    if text.strip().lower() in ("", "none"):
        return ()
    cams = tuple(c.strip() for c in text.split(",") if c.strip())
    bad = [c for c in cams if c not in CAMERA_NAMES]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown camera(s) {bad}; choose from {', '.join(CAMERA_NAMES)} or 'none'")
    return cams


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "collect",
        help="record scripted-expert demonstrations in simulation",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", required=True, help="simulated task name (e.g. clean_trash, transfer_cube)")
    p.add_argument("--episodes", type=int, required=True, help="number of successful episodes to keep")
    p.add_argument("--out", required=True, help="directory for episode_NNNNNN.hdf5 files")
    p.add_argument("--seed", type=int, default=0, help="first layout seed (default 0); attempts use seed, seed+1, ...")
    p.add_argument(
        "--cameras",
        type=parse_cameras,
        default=None,
        help="comma-separated cameras to record (default all three; 'none' for no images)",
    )
    p.add_argument("--image-size", type=parse_size, default=(480, 640), help="HxW of the images (default 480x640)")
    p.add_argument("--compress", choices=("none", "jpeg"), default="none", help="image storage (default none)")
    p.add_argument("--max-attempts", type=int, default=None, help="give up after this many seeds (default 2N+5)")
    p.add_argument("--max-steps", type=int, default=None, help="step limit per rollout (default: the task's)")
    p.add_argument("--lerobot", default=None, metavar="DIR", help="also export the episodes as a LeRobot v3.0 dataset")
    p.add_argument(
        "--resume",
        action="store_true",
        help="go on from an interrupted collection into --out: the attempts its journal "
        "(collect.journal.json) records are not made again",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_prefix_argument(p)
    p.add_argument("--subtask", default=None, help="with --prefix-skills: the subtask to demonstrate")
    p.add_argument("--threads", type=int, default=1, help="with --prefix-skills: torch CPU threads (default 1)")
    add_sweep_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hardware.interface import CAMERA_NAMES
    from hardware.sim.sweep import SweepError
    from hardware.sim.tasks import UnknownTaskError, available_task_names
    from hardware.teleop.collect import collect
    from robomatch_bt.cli._sweep import workers_from

    try:
        workers = workers_from(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.episodes <= 0:
        print(f"--episodes must be positive, got {args.episodes}", file=sys.stderr)
        return 2
    if args.task not in available_task_names():
        print(f"unknown task {args.task!r}; available: {', '.join(available_task_names())}", file=sys.stderr)
        return 2
    if args.prefix_skills or args.subtask:
        return run_from_prefix(args)
    cameras = CAMERA_NAMES if args.cameras is None else args.cameras
    bar = tqdm(total=args.episodes, desc=f"collect {args.task}", unit="ep", file=sys.stderr)
    tries = {"failed": 0}

    def on_episode(seed: int, success: bool, steps: int) -> None:
        # With parallel workers a success can arrive after the last episode was kept: that one is
        # surplus (discarded), not a failure.
        if not success:
            tries["failed"] += 1
        elif bar.n < args.episodes:
            bar.update(1)
        bar.set_postfix(failed=tries["failed"], last_steps=steps)

    try:
        summary = collect(
            args.task,
            args.episodes,
            args.out,
            seed=args.seed,
            cameras=cameras,
            image_size=args.image_size,
            compress=args.compress,
            max_attempts=args.max_attempts,
            max_steps=args.max_steps,
            on_episode=on_episode,
            workers=workers,
            ray=args.ray,
            resume=args.resume,
        )
    except (UnknownTaskError, SweepError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    exported = None
    if args.lerobot and summary.kept:
        from hardware.lerobot import export_lerobot

        exported = str(export_lerobot(args.out, args.lerobot))
    result = {
        "task": args.task,
        "kept": len(summary.kept),
        "failed": summary.failed,
        "failed_seeds": summary.failed_seeds,
        "out": str(args.out),
        "episodes": [p.name for p in summary.kept],
        "lerobot": exported,
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(f"kept {len(summary.kept)} of {args.episodes} episodes in {args.out}; {summary.failed} rollouts failed")
        if summary.failed_seeds:
            print(f"failed seeds: {summary.failed_seeds}")
        if exported:
            print(f"LeRobot dataset: {exported}")
    return 0 if len(summary.kept) == args.episodes else 1


def run_from_prefix(args: argparse.Namespace) -> int:
    """``--prefix-skills DIR --subtask NAME``: demonstrations of one subtask from the states a tree
    of the earlier subtasks' trained skills hands over in (one process, seeds from ``--seed``)."""
    import torch
    from tqdm import tqdm

    from hardware.interface import CAMERA_NAMES
    from skills.aggregate import collect_prefix_demos

    if not (args.prefix_skills and args.subtask):
        print("error: --prefix-skills and --subtask go together", file=sys.stderr)
        return 2
    if args.lerobot:
        print("error: --lerobot exports whole expert demonstrations; not with --prefix-skills", file=sys.stderr)
        return 2
    if args.resume:
        print("error: --resume goes on with expert demonstrations; not with --prefix-skills", file=sys.stderr)
        return 2
    torch.set_num_threads(max(1, args.threads))
    try:
        prefix = [load() for load in prefix_loaders(args, args.task, args.subtask, num_threads=args.threads)]
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not prefix:
        print(
            f"error: {args.subtask!r} is the task's first subtask: use collect without --prefix-skills", file=sys.stderr
        )
        return 2
    cameras = CAMERA_NAMES if args.cameras is None else args.cameras
    limit = args.max_attempts if args.max_attempts is not None else 2 * args.episodes + 5
    seeds = range(args.seed, args.seed + limit)
    bar = tqdm(total=args.episodes, desc=f"collect {args.subtask} after trained skills", unit="ep", file=sys.stderr)
    missed = {"prefix": 0, "expert": 0}

    def tick(a: Any) -> None:
        if a.episode:
            bar.update(1)
        else:
            missed["prefix" if not a.prefix_ok else "expert"] += 1
        bar.set_postfix(prefix_failed=missed["prefix"], expert_failed=missed["expert"])

    try:
        attempts = collect_prefix_demos(
            prefix,
            args.task,
            args.subtask,
            seeds,
            args.out,
            cameras=cameras,
            image_size=args.image_size,
            compress=args.compress,
            episodes=args.episodes,
            on_attempt=tick,
        )
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    kept = [a for a in attempts if a.episode]
    result = {
        "task": args.task,
        "subtask": args.subtask,
        "prefix_skills": args.prefix_skills,
        "kept": len(kept),
        "prefix_failed_seeds": [a.seed for a in attempts if not a.prefix_ok],
        "expert_failed_seeds": [a.seed for a in attempts if a.prefix_ok and not a.done],
        "out": str(args.out),
        "episodes": [a.episode for a in kept],
    }
    if args.json:
        print(json.dumps(result))
    else:
        print(
            f"kept {len(kept)} of {args.episodes} {args.subtask} demonstrations in {args.out}; prefix failed on "
            f"{len(result['prefix_failed_seeds'])} seeds, the expert on {len(result['expert_failed_seeds'])}"
        )
    return 0 if len(kept) == args.episodes else 1
