"""The one planner factory and the one skill-library builder: every command gets its planner and
its skills here, so ``robomatch plan``, ``run``, ``run-tree``, ``eval``, ``skills list``, ``tree
validate``, ``demo`` and the voice paths cannot disagree about either.

- ``make_planner(name, ...)``: a planner by its name in ``PLANNERS`` (a new backend is one entry
  there; the CLI's ``--planner`` choices are its keys).
- ``load_library(skills, task, ...)``: the skill library of ``--skills`` for a simulated task.
- ``infer_task(instruction)`` / ``library_task(task, instruction)``: which simulated task's skills
  a command without ``--task`` uses (the one its instruction names).

The module itself is light (argument parsers import it); planners and skills load on first use.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from planners.base import Planner
    from skills.library import SkillLibrary

SIM_EXPERTS = "sim-experts"
"""The ``--skills`` value naming the simulated tasks' scripted experts (plus the classical skills)."""


@dataclass(frozen=True)
class PlannerOptions:
    """What the commands can tell a planner; each backend takes the options it knows."""

    vlm_url: str | None = None
    """OpenAI-compatible base URL (default: ``$ROBOMATCH_VLM_BASE_URL``)."""
    vlm_model: str | None = None
    vlm_timeout_s: float = 60.0
    vlm_retries: int = 3
    """Validation-feedback rounds of the VLM planner."""
    check_scene: bool = True
    """Offline planner: refuse tasks whose objects the scene image does not show."""


def _offline(options: PlannerOptions) -> Planner:
    from planners.offline import OfflinePlanner

    return OfflinePlanner(check_scene=options.check_scene)


def _vlm(options: PlannerOptions) -> Planner:
    from planners.vlm import VLMPlanner

    return VLMPlanner(
        base_url=options.vlm_url,
        model=options.vlm_model,
        timeout_s=options.vlm_timeout_s,
        max_retries=options.vlm_retries,
    )


PLANNERS: dict[str, Callable[[PlannerOptions], Planner]] = {"offline": _offline, "vlm": _vlm}
"""Planner backends by name: the embedded offline planner (no network) and any OpenAI-compatible
vision-language model server."""


def make_planner(
    name: str,
    vlm_url: str | None = None,
    vlm_model: str | None = None,
    *,
    vlm_timeout_s: float = 60.0,
    vlm_retries: int = 3,
    check_scene: bool = True,
) -> Planner:
    """A planner by name: ``offline`` (embedded, no network) or ``vlm`` (OpenAI-compatible server)."""
    factory = PLANNERS.get(name)
    if factory is None:
        from planners.base import PlanError

        raise PlanError(f"unknown planner {name!r}; valid planners: {', '.join(PLANNERS)}")
    return factory(
        PlannerOptions(
            vlm_url=vlm_url,
            vlm_model=vlm_model,
            vlm_timeout_s=vlm_timeout_s,
            vlm_retries=vlm_retries,
            check_scene=check_scene,
        )
    )


def infer_task(instruction: str) -> str | None:
    """The simulated task an instruction names, by the offline grammar (None when it names none)."""
    from planners.grammar import parse_instruction

    for intent in parse_instruction(instruction).intents:
        if intent.is_task:
            return intent.kind
    return None


def library_task(task: str | None, instruction: str | None) -> str | None:
    """The simulated task whose skills a command uses: ``task`` when given, else the one
    ``instruction`` names, else None (every task's skills)."""
    if task is not None:
        return task
    return infer_task(instruction) if instruction else None


def load_library(
    skills: str,
    task: str | None = None,
    sim_checkers: bool = False,
    backend: str | None = None,
    plugins: Sequence[str] = (),
    realtime: bool = False,
) -> SkillLibrary:
    """``sim-experts`` for the scripted experts, or a directory of trained skills (``trained``
    is the repository's committed skills).

    Trained skills replace the experts of the same name; skills no trained policy covers stay
    the experts, so a partially trained library still runs the whole task in simulation. A
    trained skill with a learned checker is ended by that checker, as on a real robot, so a
    task whose skills are all trained runs with no scripted expert in the loop. With
    ``sim_checkers`` (a diagnostic) every trained skill is ended by the simulator's
    ground-truth predicate instead, which measures the policies alone; a trained skill
    without a learned checker always is (a whole-task skill, trained with ``train
    --whole-task``, by the task's final success). ``backend`` is the learned policies' inference engine
    (``eager``, ``openvino``, ``compile``; default: each skill's own choice). ``realtime`` (a robot
    on the wall clock, e.g. the real one) tells every learned policy never to block a control
    step: PVE-DP computes its chunks in the background and holds the last command until one is
    ready. The skills of
    ``plugins`` (``MODULE:CALLABLE``) and of installed ``robomatch.skills`` entry points are
    added last; a name clash is a ``PluginError`` naming both sources.
    """
    from skills.plugins import add_plugins

    library = _base_library(skills, task, sim_checkers, backend, realtime)
    return add_plugins(library, plugins, base=f"--skills {skills}")


def _base_library(
    skills: str, task: str | None, sim_checkers: bool, backend: str | None, realtime: bool
) -> SkillLibrary:
    from skills.base import Skill
    from skills.library import SkillLibrary

    if skills == SIM_EXPERTS:
        from skills.sim_experts import sim_expert_library

        return sim_expert_library([task] if task else None)
    path = Path(skills)
    if not path.is_dir():
        raise FileNotFoundError(f"--skills must be '{SIM_EXPERTS}' or a directory of trained skills; {path} is neither")
    options: dict[str, object] = {"backend": backend} if backend else {}
    if realtime:
        options["realtime"] = True
    trained = SkillLibrary.from_directory(path, **options)
    if task is None:
        return trained  # no simulator needed: a real robot runs these
    from skills.sim_experts import sim_expert_library

    library = sim_expert_library([task])
    task_success = f"{task}_success"
    for skill in trained:
        simulated = sim_checkers or skill.meta.get("checker") != "learned"
        if skill.name in library and simulated:
            expert = library.get(skill.name)
            skill = Skill(
                spec=skill.spec, policy=skill.policy, checker=expert.checker, meta={**skill.meta, "checker": "sim"}
            )
        elif skill.spec.subtask is None and skill.spec.task == task and simulated:
            # a whole-task policy (train --whole-task) is done when the whole task is
            skill = Skill(
                spec=skill.spec,
                policy=skill.policy,
                checker=library.checker(task_success),
                meta={**skill.meta, "checker": "sim"},
            )
        library.add(skill, replace=True)
    learned = {skill.name for skill in trained}
    scripted = [s.name for s in library if s.spec.subtask is not None and s.name not in learned]
    whole = [s.name for s in trained if s.spec.subtask is None and s.spec.task == task]
    if scripted and whole and not learned - set(whole):
        # a folder of end-to-end policies: the subtask experts only run in a tree that asks for them
        log.info(
            "%s holds the whole-task skill %s of %s; a tree of its subtasks would run the scripted experts",
            path,
            ", ".join(whole),
            task,
        )
    elif scripted:
        log.warning(
            "no trained skill under %s for %s of %s: the scripted expert runs %s",
            path,
            ", ".join(scripted),
            task,
            "it" if len(scripted) == 1 else "them",
        )
    return library
