"""``robomatch plan "INSTRUCTION"``: turn an instruction (and a scene image) into a behaviour tree.

The image comes from a PNG (``--image``) or from a simulated task's ``cam_high`` (``--task`` and
``--seed``). ``--planner offline`` (the default) needs no network; ``--planner vlm`` asks an
OpenAI-compatible server (``--vlm-url`` / ``ROBOMATCH_VLM_BASE_URL``; the API key only from
``ROBOMATCH_VLM_API_KEY``, never the command line). Prints the reasoning and the tree, or with
``--json`` one object ``{"reasoning": ..., "tree": ...}``; a planning failure exits 1 with the
error on stderr. ``--voice FILE.wav`` (or ``--listen``) takes the instruction from speech; the
transcript is printed (``--json``: under ``"speech"``) and a command that cannot be mapped is
refused with what was heard.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from robomatch_bt.cli._skill_flags import add_planner_arguments, add_plugin_argument, planner_from_args
from robomatch_bt.cli.run import VoiceError, add_voice_arguments, instruction_and_library


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("plan", help="plan a behaviour tree for an instruction (offline grammar or a VLM)")
    p.add_argument(
        "instruction",
        nargs="?",
        default=None,
        help='what the robot should do, e.g. "clean up the trash on the table" (or --voice/--listen)',
    )
    scene = p.add_mutually_exclusive_group()
    scene.add_argument("--image", default=None, help="scene image (PNG/JPEG) seen from the high camera")
    scene.add_argument("--task", default=None, help="render the scene of this simulated task (cam_high)")
    p.add_argument("--seed", type=int, default=0, help="layout seed of --task (default 0)")
    add_planner_arguments(p)
    p.add_argument(
        "--skills",
        default="sim-experts",
        help="skill library: 'sim-experts' (scripted experts of the simulated tasks + classical skills) or a "
        "directory of trained skills; the task's (--task, else the one the instruction names, as run and "
        "run-tree use), every task's when the instruction names none",
    )
    p.add_argument("--out", default=None, help="also write the tree JSON to this file (for robomatch run-tree)")
    p.add_argument("--json", action="store_true", help='print {"reasoning": ..., "tree": ...} as JSON')
    add_plugin_argument(p)
    add_voice_arguments(p)
    p.set_defaults(func=_run)


def _task(args: argparse.Namespace) -> str | None:
    """The simulated task whose skills the plan uses: as ``run`` picks it (None: every task's)."""
    from robomatch_bt.factories import library_task

    return library_task(args.task, args.instruction)


def _image(args: argparse.Namespace) -> Any:
    if args.image:
        import cv2

        bgr = cv2.imread(args.image, cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"cannot read the image {args.image!r} (expected a PNG or JPEG file)")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if args.task:
        from hardware.sim.robot import SimRobot

        robot = SimRobot(args.task, seed=args.seed, cameras=("cam_high",))
        try:
            return robot.observe().images["cam_high"]
        finally:
            robot.disconnect()
    return None


def _run(args: argparse.Namespace) -> int:
    from planners.base import PlanError
    from planners.spec import tree_to_json

    transcript = None
    try:
        planner = planner_from_args(args)
        transcript, _, library = instruction_and_library(
            args, planner, _task, "error: say what to plan: an INSTRUCTION, --voice FILE.wav or --listen"
        )
        image = _image(args)
        plan = planner.plan(args.instruction, image, library)
    except VoiceError as exc:
        print(exc, file=sys.stderr)
        return exc.code
    except PlanError as exc:
        if transcript is not None:
            from planners.speech import refusal

            print(f"not understood: {refusal(transcript, exc)}", file=sys.stderr)
            return 1
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except (ValueError, KeyError, FileNotFoundError, ImportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        from hardware.atomic_file import write_text_atomic

        write_text_atomic(args.out, json.dumps({"version": 1, "tree": plan.to_dict()["tree"]}, indent=2) + "\n")
    if args.json:
        out = plan.to_dict()
        if transcript is not None:
            out["speech"] = transcript.to_dict()
        print(json.dumps(out, indent=2))
    else:
        if transcript is not None:
            print(f"Heard: {transcript.describe()}")
            print()
        print("Reasoning:")
        print(plan.reasoning or "(none given)")
        print()
        print("Tree:")
        print(tree_to_json(plan.tree))
    return 0
