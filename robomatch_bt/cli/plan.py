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
from pathlib import Path
from typing import Any

from robomatch_bt.cli._skill_flags import add_plugin_argument
from robomatch_bt.cli.run import VoiceError, add_voice_arguments, hear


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
    p.add_argument("--planner", choices=("offline", "vlm"), default="offline", help="which planner (default offline)")
    p.add_argument("--vlm-url", default=None, help="chat-completions server (default: $ROBOMATCH_VLM_BASE_URL)")
    p.add_argument("--vlm-model", default=None, help="model name (default: $ROBOMATCH_VLM_MODEL or the server's first)")
    p.add_argument("--vlm-timeout", type=float, default=60.0, help="seconds per request (default 60)")
    p.add_argument("--vlm-retries", type=int, default=3, help="validation-feedback rounds (default 3)")
    p.add_argument(
        "--skills",
        default="sim-experts",
        help="skill library: 'sim-experts' (scripted experts of the simulated tasks + classical skills; with --task "
        "only that task's, as run-tree uses) or a directory of trained skills",
    )
    p.add_argument(
        "--no-scene-check", action="store_true", help="offline: do not refuse tasks whose objects are unseen"
    )
    p.add_argument("--out", default=None, help="also write the tree JSON to this file (for robomatch run-tree)")
    p.add_argument("--json", action="store_true", help='print {"reasoning": ..., "tree": ...} as JSON')
    add_plugin_argument(p)
    add_voice_arguments(p)
    p.set_defaults(func=_run)


def _library(spec: str, task: str | None, plugins: list[str] | None = None) -> Any:
    """The skill library ``run`` and ``run-tree`` would have (one factory for every command)."""
    from robomatch_bt.command import load_library

    return load_library(spec, task, plugins=plugins or ())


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
        library = _library(args.skills, args.task, args.plugin)
        image = _image(args)
        if args.planner == "vlm":
            from planners.vlm import VLMPlanner

            planner: Any = VLMPlanner(
                base_url=args.vlm_url, model=args.vlm_model, timeout_s=args.vlm_timeout, max_retries=args.vlm_retries
            )
        else:
            from planners.offline import OfflinePlanner

            planner = OfflinePlanner(check_scene=not args.no_scene_check)
        transcript = hear(args, library, planner)
        if transcript is not None:
            args.instruction = transcript.text
        elif not args.instruction:
            print("error: say what to plan: an INSTRUCTION, --voice FILE.wav or --listen", file=sys.stderr)
            return 2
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
        Path(args.out).write_text(json.dumps({"version": 1, "tree": plan.to_dict()["tree"]}, indent=2) + "\n")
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
