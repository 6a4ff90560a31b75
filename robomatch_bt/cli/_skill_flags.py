"""Flags shared by every command that loads skills: ``--backend`` (the inference engine of
learned PVE-DP policies) and ``--plugin`` (skills from outside the repository)."""

from __future__ import annotations

import argparse


def add_backend_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend",
        choices=("eager", "openvino", "compile"),
        default=None,
        help="inference engine of learned policies: eager torch, OpenVINO (compiled for this CPU, bf16 where it "
        "has AMX) or torch.compile (default: each skill's skill.json, else eager; falls back to eager with a "
        "warning when the engine is missing)",
    )


def add_plugin_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="MODULE:CALLABLE",
        help="add the skills this callable returns (a Skill, a list of them or a SkillLibrary); MODULE may be "
        "a path to a .py file; repeatable. Installed 'robomatch.skills' entry points are always added",
    )
