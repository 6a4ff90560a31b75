"""``robomatch sim``: roll out a simulated task's scripted expert and report every stage.

Prints each stage (name, reached or not, first control step) and the final success; ``--json``
prints one JSON object instead (task, seed, success, steps, stages, subtasks). ``--video`` writes
``cam_high`` as an mp4 (``.mp4``/``.avi``, OpenCV ``mp4v``) or as a PNG strip of evenly spaced
frames (``.png``). Exit code 0 when the expert succeeded, 1 when it did not, 2 on a usage error
(for example an unknown task; the message lists the valid names).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "sim",
        help="roll out a simulated task's scripted expert and report its stages",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--task", default="clean_trash", help="registered task name (default clean_trash)")
    p.add_argument("--seed", type=int, default=0, help="layout seed (default 0)")
    p.add_argument("--max-steps", type=int, default=None, help="episode limit in control steps (default: the task's)")
    p.add_argument(
        "--video", type=Path, default=None, help="write cam_high: FILE.mp4 / FILE.avi video or FILE.png strip"
    )
    p.add_argument(
        "--fps", type=int, default=25, help="video frame rate; frames are taken every 50/fps steps (default 25)"
    )
    p.add_argument("--frames", type=int, default=8, help="frames in a PNG strip (default 8)")
    p.add_argument("--size", default="240x320", help="video frame size HxW (default 240x320; ALOHA's is 480x640)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.set_defaults(func=run_sim)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise ValueError(f"--size must look like 240x320 (height x width), got {text!r}") from exc
    if not (0 < h <= 480 and 0 < w <= 640):
        raise ValueError(f"--size must be at most 480x640, got {text!r}")
    return h, w


def _write_video(path: Path, frames: list[Any], fps: int, strip_frames: int) -> None:
    import cv2
    import numpy as np

    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".png":
        idx = np.linspace(0, len(frames) - 1, num=min(strip_frames, len(frames))).round().astype(int)
        strip = np.concatenate([frames[i] for i in idx], axis=1)
        if not cv2.imwrite(str(path), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {path}")
        return
    h, w = frames[0].shape[:2]
    fourcc = cv2.VideoWriter.fourcc(*"mp4v")
    writer = cv2.VideoWriter(str(path), fourcc, float(fps), (w, h))
    if not writer.isOpened():
        raise OSError(f"could not open a video writer for {path}")
    try:
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()


def run_sim(args: argparse.Namespace) -> int:
    from hardware.sim.tasks import TaskUnavailableError, UnknownTaskError, available_task_names, task_names

    if args.task not in task_names():
        print(f"error: unknown task {args.task!r}; valid task names: {', '.join(task_names())}", file=sys.stderr)
        return 2
    video = args.video
    if video is not None and video.suffix.lower() not in (".mp4", ".avi", ".png"):
        print(f"error: --video must end in .mp4, .avi or .png, got {str(video)!r}", file=sys.stderr)
        return 2
    try:
        size = _parse_size(args.size)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.fps <= 0 or args.fps > 50:
        print(f"error: --fps must be in 1..50, got {args.fps}", file=sys.stderr)
        return 2

    from hardware.sim.render import ensure_gl_backend
    from hardware.sim.robot import SimRobot
    from hardware.sim.rollout import rollout_expert

    ensure_gl_backend()
    try:
        robot = SimRobot(args.task, seed=args.seed, render=False)
    except (UnknownTaskError, TaskUnavailableError) as exc:
        print(f"error: {exc}; available: {', '.join(available_task_names())}", file=sys.stderr)
        return 2
    frames: list[Any] = []
    callback = None
    renderer = None
    if video is not None:
        from hardware.sim.render import CameraRenderer

        renderer = CameraRenderer(robot.model, *size)
        every = 10 if video.suffix.lower() == ".png" else max(1, round(50 / args.fps))

        def callback(step: int, obs: Any, action: Any, subtask: str) -> None:
            if step % every == 0:
                frames.append(renderer.render(robot.data, ["cam_high"])["cam_high"])

    result = rollout_expert(robot, max_steps=args.max_steps, on_step=callback)
    if renderer is not None:
        frames.append(renderer.render(robot.data, ["cam_high"])["cam_high"])
        renderer.close()
        _write_video(video, frames, args.fps, args.frames)
    out = result.to_dict()
    if video is not None:
        out["video"] = str(video)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"task {result.task}  seed {result.seed}")
        width = max(len(s.name) for s in result.stages)
        for stage in result.stages:
            mark = "yes" if stage.success else "no "
            at = f"step {stage.step}" if stage.step is not None else "-"
            print(f"  {stage.name:<{width}}  {mark}  {at}")
        print(
            f"success: {'yes' if result.success else 'no'}  ({result.steps} steps, {result.steps * robot.spec.dt:.1f} s)"
        )
        if video is not None:
            print(f"video: {video} ({len(frames)} frames)")
    return 0 if result.success else 1
