"""``robomatch demo``: the main job on embedded defaults — the offline planner turns one sentence
into a behaviour tree that the best available skills run on the simulated ``clean_trash`` task,
recorded for Rerun, with a film strip of its subtasks."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

DEFAULT_INSTRUCTION = "please clean up the trash"


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("demo", help="run the end-to-end demo on embedded defaults", description=__doc__)
    p.add_argument("--out", default="demo_out", help="where the recording, strip and logs go (default demo_out/)")
    p.add_argument("--seed", type=int, default=3, help="layout seed (default 3)")
    p.add_argument("--instruction", default=DEFAULT_INSTRUCTION, help=f"what to do (default {DEFAULT_INSTRUCTION!r})")
    p.add_argument(
        "--skills", default=None, help="trained skills directory (default: trained/ if present, else sim-experts)"
    )
    p.set_defaults(func=_demo)


def best_skills(task: str, root: Path = Path("trained")) -> str:
    """``root`` when it holds trained skills for ``task`` (they replace those experts), else ``sim-experts``."""
    for meta in root.glob("*/skill.json"):
        try:
            if json.loads(meta.read_text()).get("task") == task:
                return str(root)
        except (OSError, ValueError):
            continue
    return "sim-experts"


def _demo(args: argparse.Namespace) -> int:
    from robomatch_bt.cli.run import add_run_arguments, run_cli

    out = Path(args.out)
    skills = args.skills if args.skills is not None else best_skills("clean_trash")
    parser = argparse.ArgumentParser()
    parser.add_argument("instruction")
    add_run_arguments(parser)
    run_args = parser.parse_args(
        [
            args.instruction,
            "--task",
            "clean_trash",
            "--seed",
            str(args.seed),
            "--skills",
            skills,
            "--rerun",
            str(out / "run.rrd"),
            "--strip",
            str(out / "cam_high_strip.png"),
            "--log-dir",
            str(out / "transitions"),
        ]
    )
    print(f"demo: {args.instruction!r} on simulated clean_trash (seed {args.seed}), skills: {skills}")
    code = run_cli(run_args)
    print(f"\nRecording: {out / 'run.rrd'} — view it with `.venv/bin/rerun {out / 'run.rrd'}`")
    return code
