"""``robomatch teleop``: record demonstrations by teleoperation, in simulation or on the real robot.

``--sim --task T`` runs the whole teleoperation session in simulation, with a simulated cockpit
played by the task's scripted expert (leader readings and pedal pitches through the inverse
mappings). ``--config real.yaml`` drives the real robot from the cockpit in the file's
``cockpit`` section: type ``m`` + Enter to mark the end of a subtask (or press the pedal button),
``q`` + Enter to end the episode; Ctrl-C stops the robot and keeps the episode as ``.partial``.
"""

from __future__ import annotations

import argparse
import json
import select
import sys
from typing import Any

from robomatch_bt.cli.collect import parse_cameras, parse_size

EPILOG = """examples:
  robomatch teleop --sim --task transfer_cube --out data/teleop_sim
  robomatch teleop --config examples/real_robot.yaml --task wipe_table --episodes 10 --out data/wipe
"""


class KeyboardInput:
    """Non-blocking line commands on stdin: 'm' marks a subtask end, 'q' ends the episode."""

    def __init__(self) -> None:
        self.quit = False
        self._marks = 0

    def _poll(self) -> None:
        while sys.stdin in select.select([sys.stdin], [], [], 0.0)[0]:
            line = sys.stdin.readline()
            if not line:
                return
            cmd = line.strip().lower()
            if cmd.startswith("q"):
                self.quit = True
            elif cmd.startswith("m"):
                self._marks += 1

    def mark(self) -> bool:
        self._poll()
        if self._marks:
            self._marks -= 1
            return True
        return False

    def should_stop(self) -> bool:
        self._poll()
        if self.quit:
            self.quit = False
            return True
        return False


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "teleop",
        help="teleoperate and record episodes (simulated cockpit or the real robot)",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", action="store_true", help="simulated robot and expert-driven cockpit")
    where.add_argument("--config", metavar="REAL.yaml", help="real robot and cockpit described by this file")
    p.add_argument("--task", required=True, help="task name (recorded in the episodes; the simulated task with --sim)")
    p.add_argument("--instruction", default=None, help="instruction stored with the episodes")
    p.add_argument("--subtasks", default=None, help="comma-separated subtask names for the marks, in order")
    p.add_argument("--episodes", type=int, default=1, help="episodes to record (default 1)")
    p.add_argument("--out", default="data/teleop", help="episode directory (default data/teleop)")
    p.add_argument("--seed", type=int, default=0, help="simulated layout seed (default 0)")
    p.add_argument("--cameras", type=parse_cameras, default=None, help="simulated cameras (default all three)")
    p.add_argument("--image-size", type=parse_size, default=(240, 320), help="simulated HxW (default 240x320)")
    p.add_argument("--compress", choices=("none", "jpeg"), default="none")
    p.add_argument("--max-steps", type=int, default=3000, help="step limit of an episode (default 3000)")
    p.add_argument("--realtime", action="store_true", help="pace the simulated session at 50 Hz wall clock")
    p.add_argument(
        "--pedal-filter",
        choices=("auto", "filtered", "unfiltered"),
        default="auto",
        help="pedal low-pass + slew limit: 'auto' = filtered on the real robot, unfiltered in simulation "
        "(the expert's base commands are already smooth; the filter's lag makes it overshoot)",
    )
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=run)


def _print(results: list[Any], as_json: bool) -> None:
    rows = [
        {
            "path": str(r.path) if r.path else None,
            "steps": r.steps,
            "marks": r.marks,
            "mean_rate_hz": r.mean_rate_hz,
            "stopped_by": r.stopped_by,
            "overruns": r.overruns,
        }
        for r in results
    ]
    if as_json:
        print(json.dumps(rows))
        return
    for row in rows:
        print(
            f"{row['path']}: {row['steps']} steps, {len(row['marks'])} marks, {row['mean_rate_hz']:.1f} Hz, "
            f"ended by {row['stopped_by']}"
        )


def run(args: argparse.Namespace) -> int:
    if args.sim:
        return _run_sim(args)
    return _run_real(args)


def _run_sim(args: argparse.Namespace) -> int:
    from hardware.interface import CAMERA_NAMES
    from hardware.sim.robot import SimRobot
    from hardware.sim.tasks import available_task_names
    from hardware.teleop.devices import SimLeader
    from hardware.teleop.mapping import PedalMapping
    from hardware.teleop.session import TeleopSession

    if args.task not in available_task_names():
        print(f"unknown task {args.task!r}; available: {', '.join(available_task_names())}", file=sys.stderr)
        return 2
    cameras = CAMERA_NAMES if args.cameras is None else args.cameras
    results = []
    with SimRobot(
        args.task, seed=args.seed, cameras=cameras, image_size=args.image_size, render=bool(cameras)
    ) as robot:
        for k in range(args.episodes):
            robot.reset(args.seed + k)
            filtered = args.pedal_filter == "filtered"
            pedal_map = PedalMapping.default() if filtered else PedalMapping.unfiltered()
            cockpit = SimLeader(robot.task, pedals=pedal_map)
            session = TeleopSession(
                robot,
                cockpit,
                cockpit.pedal_device(),
                args.out,
                task=args.task,
                instruction=args.instruction or robot.task.instruction,
                marks=[cockpit.poll_mark],
                pedal_mapping=PedalMapping.default() if filtered else PedalMapping.unfiltered(),
                realtime=args.realtime,
                compress=args.compress,
            )
            results += session.run(1, max_steps=args.max_steps)
    _print(results, args.json)
    return 0 if all(r.path is not None for r in results) else 1


def _run_real(args: argparse.Namespace) -> int:
    from hardware.real.arms import WidowX250Leader
    from hardware.real.config import ConfigError
    from hardware.real.dynamixel import DynamixelBus
    from hardware.real.robot import RealRobot, make_imu
    from hardware.teleop.devices import ImuPedals, RealLeaders
    from hardware.teleop.mapping import PedalMapping
    from hardware.teleop.session import TeleopSession

    try:
        robot = RealRobot.from_config(args.config)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    cockpit = robot.config.cockpit
    if cockpit is None or set(cockpit.leaders) != {"left", "right"} or set(cockpit.pedals) != {"left", "right"}:
        print(f"{args.config} needs a 'cockpit' section with left/right leaders and pedals", file=sys.stderr)
        return 2
    leaders = RealLeaders(
        *(
            WidowX250Leader(
                DynamixelBus(
                    cockpit.leaders[s].port, cockpit.leaders[s].baudrate, latency_ms=cockpit.leaders[s].latency_ms
                ),
                name=s,
            )
            for s in ("left", "right")
        )
    )
    pedals = ImuPedals(make_imu(cockpit.pedals["left"], "left_pedal"), make_imu(cockpit.pedals["right"], "right_pedal"))
    keys = KeyboardInput()
    names = [s.strip() for s in args.subtasks.split(",")] if args.subtasks else None
    print("type m + Enter to mark a subtask end, q + Enter to end an episode; close both leader grippers to start")
    with robot:
        session = TeleopSession(
            robot,
            leaders,
            pedals,
            args.out,
            task=args.task,
            instruction=args.instruction or "",
            subtask_names=names,
            marks=[keys.mark],
            should_stop=keys.should_stop,
            pedal_mapping=PedalMapping.unfiltered() if args.pedal_filter == "unfiltered" else PedalMapping.default(),
            realtime=True,
            compress=args.compress,
        )
        results = session.run(args.episodes, max_steps=args.max_steps)
    _print(results, args.json)
    low = [r for r in results if r.mean_rate_hz and r.mean_rate_hz < 42.0]
    if low:
        print(f"{len(low)} episode(s) fell below 42 Hz (flagged low_rate in the file); consider re-recording")
    return 0
