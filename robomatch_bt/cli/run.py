"""``robomatch run "INSTRUCTION"``: one sentence to a finished task, in simulation or on the robot.

Observe the scene, plan (offline grammar or a VLM), validate, build the tree, execute with
replanning on failure, and report the status, the subtasks and where the logs are.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from robomatch_bt.cli._skill_flags import add_backend_argument, add_plugin_argument

EPILOG = """examples:
  robomatch run "please clean up the trash" --task clean_trash --seed 3 --rerun run.rrd
  robomatch run "hand the cube over" --task transfer_cube --json
  robomatch run "clean up the trash" --planner vlm --vlm-url http://127.0.0.1:8000/v1 --vlm-model glm-4.1v
  robomatch run "clean up the trash" --robot examples/real_robot.yaml --skills trained/
"""


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    where = p.add_argument_group("where to run")
    where.add_argument("--task", default=None, help="simulated task (default: inferred from the instruction)")
    where.add_argument("--seed", type=int, default=0, help="simulated layout seed (default 0)")
    where.add_argument(
        "--robot", default=None, metavar="REAL.yaml", help="run on the real robot described by this file"
    )
    how = p.add_argument_group("planning and skills")
    how.add_argument(
        "--planner", choices=("offline", "vlm"), default="offline", help="planner backend (default offline)"
    )
    how.add_argument("--vlm-url", default=None, help="OpenAI-compatible base URL (or ROBOMATCH_VLM_BASE_URL)")
    how.add_argument("--vlm-model", default=None, help="model name on that server (or ROBOMATCH_VLM_MODEL)")
    how.add_argument(
        "--skills",
        default="sim-experts",
        help="'sim-experts' (scripted experts) or a directory of trained skills, e.g. 'trained' (default sim-experts)",
    )
    how.add_argument(
        "--sim-checkers",
        action="store_true",
        help="end trained skills by the simulator's ground truth instead of their learned checkers (diagnostic)",
    )
    how.add_argument("--max-replans", type=int, default=2, help="replans after a failure (default 2)")
    out = p.add_argument_group("output")
    out.add_argument("--rerun", default=None, metavar="FILE.rrd", help="write a Rerun recording of the run")
    out.add_argument("--spawn", action="store_true", help="show the run live in a Rerun viewer")
    out.add_argument("--log-dir", default="runs", help="where the transition log goes (default runs/)")
    out.add_argument("--max-seconds", type=float, default=None, help="time limit of the run (default: task-specific)")
    out.add_argument("--cameras", default="cam_high", help="comma-separated cameras to render (default cam_high)")
    out.add_argument("--strip", default=None, metavar="FILE.png", help="write a cam_high film strip of the subtasks")
    out.add_argument("--json", action="store_true", help="print one JSON object with the result")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a natural-language command end to end",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("instruction", help='what to do, e.g. "please clean up the trash"')
    add_run_arguments(p)
    add_backend_argument(p)
    add_plugin_argument(p)
    p.set_defaults(func=run_cli)


def infer_task(instruction: str) -> str | None:
    """The simulated task an instruction names, by the offline grammar (None when it names none)."""
    from planners.grammar import parse_instruction

    for intent in parse_instruction(instruction).intents:
        if intent.is_task:
            return intent.kind
    return None


def _sim_task(args: argparse.Namespace) -> str | None:
    """The simulated task to run (None on the real robot)."""
    if args.robot:
        return None
    task: str | None = args.task or infer_task(args.instruction)
    if task is None:
        from hardware.sim.tasks import task_names

        raise SystemExit(
            f"error: cannot tell which simulated task {args.instruction!r} is about; "
            f"pass --task (one of: {', '.join(task_names())})"
        )
    return task


def _make_robot(args: argparse.Namespace, task: str | None, cameras: tuple[str, ...]) -> Any:
    if task is None:
        from hardware.real.robot import RealRobot

        return RealRobot.from_config(args.robot)
    from hardware.sim.robot import SimRobot

    return SimRobot(task, seed=args.seed, cameras=cameras, render=True)


def _cameras(args: argparse.Namespace, library: Any) -> tuple[str, ...]:
    """The cameras asked for plus every camera a learned skill in the library reads."""
    from robomatch_bt.command import cameras_needed

    return cameras_needed(library, tuple(c.strip() for c in args.cameras.split(",") if c.strip()))


def run_cli(args: argparse.Namespace) -> int:
    from hardware.interface import Robot
    from planners.base import PlanError
    from planners.spec import TreeSpecError
    from robomatch_bt.command import load_library, make_planner, run_command
    from robomatch_bt.rendering import RenderEvery

    try:
        planner = make_planner(args.planner, args.vlm_url, args.vlm_model)
    except PlanError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    learned = args.skills != "sim-experts"
    try:
        task = _sim_task(args)
        # Learned skills load before the robot: their cameras decide what the robot renders.
        library = load_library(
            args.skills, task, sim_checkers=args.sim_checkers, backend=args.backend, plugins=args.plugin
        )
        robot = _make_robot(args, task, _cameras(args, library))
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sink = None
    if args.rerun or args.spawn:
        from robomatch_bt.viz import RecordingRobot, RerunSink

        sink = RerunSink(args.rerun, spawn=args.spawn, camera_every=2)
    driven: Robot = robot
    if task is not None and not learned:
        every = 2 if sink is not None else (5 if args.strip else 0)
        driven = RenderEvery(robot, every=every)  # type: ignore[assignment]
    strip = None
    if args.strip:
        from robomatch_bt.filmstrip import FilmStrip

        strip = FilmStrip(driven)
        driven = strip  # type: ignore[assignment]
    if sink is not None:
        driven = RecordingRobot(driven, sink)  # type: ignore[arg-type]
    max_seconds = args.max_seconds
    if max_seconds is None and task is not None:
        max_seconds = 2.0 * robot.task.max_steps * robot.spec.dt
    try:
        with driven:
            result = run_command(
                args.instruction,
                driven,
                library,
                planner,
                log_dir=Path(args.log_dir),
                sink=sink,
                max_seconds=max_seconds,
                max_replans=args.max_replans,
                listeners=[strip.on_transition] if strip is not None else None,
            )
    except (PlanError, TreeSpecError) as exc:
        print(f"planning failed: {exc}", file=sys.stderr)
        return 1
    finally:
        if sink is not None:
            sink.close()
    summary = result.summary()
    if strip is not None:
        try:
            summary["strip_file"] = str(strip.save(args.strip))
        except (ValueError, OSError) as exc:
            print(f"warning: no film strip: {exc}", file=sys.stderr)
    if task is not None:
        summary = {"task": task, "seed": args.seed, **summary}
    if args.json:
        print(json.dumps(summary))
    else:
        _print_report(summary)
    return result.exit_code()


def _print_report(s: dict[str, Any]) -> None:
    where = f" on {s['task']} seed {s['seed']}" if "task" in s else ""
    print(f"{s['status']}{where}: {s['instruction']!r}")
    if s.get("reason"):
        print(f"  reason: {s['reason']}")
    print(f"  plan ({s['planner']}, {s['plan_seconds'] * 1000:.0f} ms): {s['reasoning']}")
    print(f"  {'subtask':<24} {'status':<10} {'duration':>9}")
    for sub in s["subtasks"]:
        print(f"  {sub['skill']:<24} {sub['status']:<10} {sub.get('duration_s', 0.0):>8.2f}s")
    print(
        f"  {s['ticks']} ticks, {s['sim_time']:.1f} s robot time, {s['wall_time']:.1f} s wall, replans: {s['replans']}"
    )
    print(f"  transitions: {s['transitions_file']}")
    if s.get("strip_file"):
        print(f"  film strip: {s['strip_file']}")
    if s.get("rerun_file"):
        print(f"  rerun: {s['rerun_file']}  (open with: rerun {s['rerun_file']})")
