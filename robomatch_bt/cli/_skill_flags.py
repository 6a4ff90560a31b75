"""Flags shared by the commands that plan or load skills, and the one way each turns its parsed
flags into a planner and a skill library (both through ``robomatch_bt.factories``).

Skills: ``--backend`` (the inference engine of learned PVE-DP policies) and ``--plugin``
(skills from outside the repository); ``library_from_args`` reads them with ``--skills`` and
``--sim-checkers`` where a command has those. Planning: ``add_planner_arguments`` and
``planner_from_args``.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from robomatch_bt import factories
from robomatch_bt.factories import PLANNERS, PlannerOptions

if TYPE_CHECKING:
    from planners.base import Planner
    from skills.library import SkillLibrary


def add_backend_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend",
        choices=("eager", "openvino", "compile"),
        default=None,
        help="inference engine of learned policies: eager torch, OpenVINO (compiled for this CPU, bf16 where it "
        "has AMX) or torch.compile (default: each skill's skill.json, else eager; falls back to eager with a "
        "warning when the engine is missing)",
    )


def add_prefix_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--prefix-skills",
        metavar="DIR",
        default=None,
        help="start each attempt where a tree of the trained skills in DIR (e.g. trained) hands over: run "
        "the skills of the earlier subtasks, each ended by its own checker (default: the scripted expert's "
        "prefix, the state the demonstrations start from)",
    )


def prefix_loaders(args: argparse.Namespace, task: str, subtask: str | None, **options: Any) -> list[Any]:
    """Picklable loaders of the ``--prefix-skills`` skills before ``subtask`` (empty without the flag)."""
    from functools import partial
    from pathlib import Path

    from hardware.sim.tasks import get_task
    from skills.library import load_skill_dir, prefix_skill_dirs

    if not getattr(args, "prefix_skills", None) or subtask is None:
        return []
    names = [s.name for s in get_task(task).subtasks()]
    dirs = prefix_skill_dirs(Path(args.prefix_skills), task, names, subtask)
    return [partial(load_skill_dir, d, **options) for d in dirs]


def add_plugin_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plugin",
        action="append",
        default=[],
        metavar="MODULE:CALLABLE",
        help="add the skills this callable returns (a Skill, a list of them or a SkillLibrary); MODULE may be "
        "a path to a .py file; repeatable. Installed 'robomatch.skills' entry points are always added",
    )


def library_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments of ``load_library`` that a command's flags give (absent flags: defaults)."""
    return {
        "sim_checkers": bool(getattr(args, "sim_checkers", False)),
        "backend": getattr(args, "backend", None),
        "plugins": list(getattr(args, "plugin", None) or ()),
        # a real robot runs on the wall clock: its learned policies must never block a control step
        "realtime": bool(getattr(args, "robot", None)),
    }


def library_from_args(args: argparse.Namespace, task: str | None) -> SkillLibrary:
    """The skill library of ``--skills`` for ``task`` (None: every task's), as every command builds it."""
    return factories.load_library(args.skills, task, **library_options(args))


def add_planner_arguments(p: argparse.ArgumentParser | Any, default: str = "offline") -> None:
    """``--planner`` and its backends' options (``p`` may be an argument group)."""
    defaults = PlannerOptions()
    p.add_argument("--planner", choices=tuple(PLANNERS), default=default, help=f"planner backend (default {default})")
    p.add_argument("--vlm-url", default=None, help="OpenAI-compatible base URL (default: $ROBOMATCH_VLM_BASE_URL)")
    p.add_argument("--vlm-model", default=None, help="model name (default: $ROBOMATCH_VLM_MODEL or the server's first)")
    p.add_argument(
        "--vlm-timeout",
        type=float,
        default=defaults.vlm_timeout_s,
        help=f"seconds per request (default {defaults.vlm_timeout_s:g})",
    )
    p.add_argument(
        "--vlm-retries",
        type=int,
        default=defaults.vlm_retries,
        help=f"validation-feedback rounds (default {defaults.vlm_retries})",
    )
    p.add_argument(
        "--no-scene-check", action="store_true", help="offline: do not refuse tasks whose objects are unseen"
    )


def planner_from_args(args: argparse.Namespace) -> Planner:
    """The planner the flags of ``add_planner_arguments`` name (``PlanError`` for an unknown one)."""
    return factories.make_planner(
        args.planner,
        args.vlm_url,
        args.vlm_model,
        vlm_timeout_s=args.vlm_timeout,
        vlm_retries=args.vlm_retries,
        check_scene=not args.no_scene_check,
    )
