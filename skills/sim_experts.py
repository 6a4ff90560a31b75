"""The simulated tasks' scripted experts as skills, so trees run end to end without training.

Every registered task contributes one skill per subtask, named by the subtask
(``clean_trash``: ``grasp_trash``, ``move_to_bin``, ``throw_trash``, ``return_to_start``). The
policy is the subtask's scripted controller; the checker is the subtask's ``done`` predicate on
the simulator's privileged state. Each task's final success is a named checker
``<task>_success`` for ``condition`` nodes. The classical skills (``move_base``, ``home_arms``,
``open_gripper``) are added too.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable

from pydantic import BaseModel

from hardware.interface import Action, Observation
from hardware.sim.tasks import TaskUnavailableError, available_task_names, get_task
from hardware.sim.tasks.base import SubtaskController, Task
from skills.base import Policy, Skill, SkillSpec
from skills.checkers import PredicateChecker
from skills.classical import classical_skills
from skills.library import SkillLibrary

log = logging.getLogger(__name__)


class ExpertPolicy(Policy):
    """A subtask's scripted controller as a policy: ``reset`` forgets its plan, ``act`` delegates."""

    def __init__(
        self,
        controller: SubtaskController,
        skill_name: str,
        make: Callable[[], SubtaskController] | None = None,
    ) -> None:
        self.controller = controller
        self.skill_name = skill_name
        self._make = make

    def fresh(self) -> ExpertPolicy:
        """A new controller of the same subtask (controllers hold kinematic copies; none is shared)."""
        if self._make is None:
            return super().fresh()  # type: ignore[return-value]
        return ExpertPolicy(self._make(), self.skill_name, self._make)

    def reset(self, args: BaseModel) -> None:
        self.controller.reset()

    def act(self, obs: Observation) -> Action:
        if obs.sim is None:
            raise RuntimeError(
                f"simulated expert {self.skill_name!r} needs the simulator's privileged state (obs.sim is None); "
                "on a real robot use a trained skill instead"
            )
        return self.controller.act(obs)


def _controller_factory(task: Task, name: str) -> Callable[[], SubtaskController]:
    return lambda: task.controllers()[name]


def task_skills(task: Task) -> list[Skill]:
    """One skill per subtask of ``task``: its scripted controller plus its ``done`` predicate."""
    controllers = task.controllers()
    out: list[Skill] = []
    for sub in task.subtasks():
        if sub.name not in controllers:
            raise ValueError(f"task {task.name!r} has no controller for subtask {sub.name!r}")
        spec = SkillSpec(
            name=sub.name,
            description=sub.description,
            arms=sub.arms,  # type: ignore[arg-type]
            subtask=sub.name,
            task=task.name,
            timeout_s=sub.timeout_s,
        )
        out.append(
            Skill(
                spec=spec,
                policy=ExpertPolicy(controllers[sub.name], sub.name, make=_controller_factory(task, sub.name)),
                checker=PredicateChecker(sub.done, sub.name),
                meta={"kind": "sim_expert", "task": task.name},
            )
        )
    return out


def sim_expert_library(tasks: list[str] | None = None) -> SkillLibrary:
    """Simulated-expert skills of ``tasks`` (default: every task whose module exists), plus classical skills.

    A subtask name already taken by an earlier task is added as ``<task>.<name>`` instead.
    """
    names = list(tasks) if tasks is not None else available_task_names()
    lib = SkillLibrary()
    for name in names:
        try:
            task = get_task(name)
        except TaskUnavailableError:
            if tasks is not None:
                raise
            log.warning("task %s is registered but cannot be loaded; its skills are left out", name)
            continue
        for s in task_skills(task):
            if s.name in lib:
                qualified = f"{task.name}.{s.name}"
                log.info("skill name %s is taken; adding task %s's as %s", s.name, task.name, qualified)
                s.spec = dataclasses.replace(s.spec, name=qualified)
            lib.add(s)
        lib.add_checker(
            f"{task.name}_success",
            PredicateChecker(task.success, f"{task.name}_success"),
            f"The whole {task.name} task is done: {task.description}",
        )
    for s in classical_skills():
        lib.add(s, replace=False)
    return lib
