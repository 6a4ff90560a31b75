"""``robomatch run-tree FILE.json --task T --seed S``: run a tree file in simulation with the
simulated-expert skills (or trained ones, ``--skills trained``) and report how it went (``--json``
for one machine-readable object)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hardware.interface import Observation, RobotWrapper
from robomatch_bt.cli._skill_flags import add_backend_argument, add_plugin_argument, library_from_args


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("run-tree", help="run a behaviour-tree file on a simulated task")
    p.add_argument("file", help="a tree JSON file")
    p.add_argument("--task", required=True, help="simulated task (for example clean_trash)")
    p.add_argument("--seed", type=int, default=0, help="layout seed (default 0)")
    p.add_argument("--log-dir", default="runs/transitions", help="where the transition JSONL goes")
    p.add_argument("--json", action="store_true", help="print one JSON object with the result")
    p.add_argument("--max-seconds", type=float, default=None, help="simulated time limit (default: 1.5x the task's)")
    p.add_argument("--video", default=None, help="also record cam_high to this .mp4 file (slower)")
    p.add_argument(
        "--skills",
        default="sim-experts",
        help="'sim-experts' or a directory of trained skills, e.g. 'trained' (default sim-experts)",
    )
    p.add_argument(
        "--sim-checkers",
        action="store_true",
        help="end trained skills by the simulator's ground truth instead of their learned checkers (diagnostic)",
    )
    add_backend_argument(p)
    add_plugin_argument(p)
    p.set_defaults(func=_run)


class _VideoRecorder(RobotWrapper):
    """Wraps a simulated robot and writes each observed ``cam_high`` frame to an mp4."""

    def __init__(self, robot: Any, path: Path, fps: float) -> None:
        super().__init__(robot)
        self._path = path
        self._fps = fps
        self._writer: Any = None
        self.frames = 0

    def observe(self) -> Observation:
        import cv2

        obs = self.robot.observe()
        frame = obs.images.get("cam_high")
        if frame is not None:
            if self._writer is None:
                h, w = frame.shape[:2]
                self._path.parent.mkdir(parents=True, exist_ok=True)
                fourcc = cv2.VideoWriter.fourcc(*"mp4v")
                self._writer = cv2.VideoWriter(str(self._path), fourcc, self._fps, (w, h))
            self._writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            self.frames += 1
        return obs

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None


def _run(args: argparse.Namespace) -> int:
    if args.video or args.skills != "sim-experts":
        from hardware.sim.render import ensure_gl_backend

        ensure_gl_backend()
    from hardware.sim.robot import SimRobot
    from hardware.sim.tasks import TaskUnavailableError, UnknownTaskError
    from planners.spec import TreeSpecError, validate
    from robomatch_bt.command import cameras_needed
    from robomatch_bt.compose import load_tree
    from robomatch_bt.executive import Executive

    try:
        tree = load_tree(args.file)
        # learned skills load before the robot: their cameras decide what it renders
        library = library_from_args(args, args.task)
        # every problem against the library is found before a robot or a log file exists
        validate(tree, library)
    except TreeSpecError as exc:
        print(f"{args.file}: invalid tree: {'; '.join(exc.problems)}", file=sys.stderr)
        return 1
    except (UnknownTaskError, TaskUnavailableError, FileNotFoundError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    video = Path(args.video) if args.video else None
    cameras = cameras_needed(library, ("cam_high",))
    learned = args.skills != "sim-experts"
    # lazy: a camera renders when a skill, the video or the viewer reads it, not on every step
    robot = SimRobot(args.task, seed=args.seed, render=video is not None or learned, cameras=cameras, lazy_images=True)
    max_seconds = args.max_seconds
    if max_seconds is None:
        max_seconds = 1.5 * robot.task.max_steps * robot.spec.dt
    recorder = _VideoRecorder(robot, video, 1.0 / robot.spec.dt) if video is not None else None
    try:
        with robot:
            ex = Executive(recorder or robot, library, dt=robot.spec.dt, lockstep=True, log_dir=args.log_dir)
            result = ex.run(tree, instruction=robot.task.instruction, max_seconds=max_seconds)
    except TreeSpecError as exc:
        print(f"{args.file}: invalid tree: {'; '.join(exc.problems)}", file=sys.stderr)
        return 1
    finally:
        if recorder is not None:
            recorder.close()
    summary = {"task": args.task, "seed": args.seed, **result.summary()}
    if video is not None:
        summary["video"] = str(video)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{result.status} on {args.task} seed {args.seed}: {result.reason}")
        print(f"  {result.ticks} ticks, {result.sim_time:.2f} s simulated, {result.wall_time:.2f} s wall")
        for s in result.subtasks:
            print(f"  {s.skill:<22} {s.status:<12} ticks {s.start_tick:>5}-{s.end_tick:<5} {s.reason}")
        print(f"  transitions: {result.transitions_file}")
        if video is not None:
            print(f"  video: {video}")
    return result.exit_code()
