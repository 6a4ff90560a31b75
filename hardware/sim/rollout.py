"""Running a task's scripted expert: its controllers in order, switching once each subtask's
``done`` holds and its controller has settled (finished the motion it is playing).

This is what ``robomatch sim``, the demonstration collectors and the expert-success benchmark
use. Stages are reported with the first control step at which each predicate held; subtask
boundaries are the steps at which the expert switched controllers (the demonstrations'
subtask marks): a grasp's segment includes its lift and hold, so a policy trained on it learns
to end in a clear, stable success state.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from hardware.interface import Action, Observation

if TYPE_CHECKING:
    from hardware.sim.tasks.base import Task

log = logging.getLogger(__name__)

StepCallback = Callable[[int, Observation, Action, str], None]
"""Called before every action: (step, observation, action, active subtask name)."""


class ExpertRobot(Protocol):
    """What an expert rollout drives: a simulated robot and the task it holds (``SimRobot`` is one).

    The robot does not know this module: callers pass it in, ``rollout_expert(robot)``."""

    task: Task
    task_name: str
    seed: int

    def observe(self) -> Observation: ...

    def act(self, action: Action) -> None: ...


@dataclass(frozen=True)
class StageResult:
    """One stage: reached or not, and the first control step at which it held (None if never)."""

    name: str
    success: bool
    step: int | None


@dataclass(frozen=True)
class SubtaskSpan:
    """The control steps [start, end) the expert spent on one subtask; ``done`` if its predicate held."""

    name: str
    start: int
    end: int
    done: bool


@dataclass
class ExpertResult:
    """The outcome of one expert rollout."""

    task: str
    seed: int
    success: bool
    steps: int
    stages: list[StageResult] = field(default_factory=list)
    subtasks: list[SubtaskSpan] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "task": self.task,
            "seed": self.seed,
            "success": self.success,
            "steps": self.steps,
            "stages": [asdict(s) for s in self.stages],
            "subtasks": [asdict(s) for s in self.subtasks],
        }


def rollout_expert(
    robot: ExpertRobot,
    max_steps: int | None = None,
    on_step: StepCallback | None = None,
    settle_steps: int = 0,
    finish_motion: bool = False,
) -> ExpertResult:
    """Roll the expert out from the robot's current state until success or ``max_steps``.

    With ``finish_motion`` the last subtask ends as every other one does: once success holds and
    its controller has settled (a hand-over's release and retreat played out), which is what a
    demonstration must show; a policy trained on a segment cut at the first successful step never
    sees the end of the motion (measured: handover_cube demonstrations held 3-6 steps of the right
    gripper opening, and the policy never opened it). The success must still hold at the end.

    The rollout stops as soon as the task's final success holds (after ``settle_steps`` more
    steps of the last controller, if asked).
    """
    task = robot.task
    limit = task.max_steps if max_steps is None else int(max_steps)
    stages = task.stages()
    subtasks = task.subtasks()
    controllers = task.controllers()
    missing = [s.name for s in subtasks if s.name not in controllers]
    if missing:
        raise ValueError(f"task {robot.task_name!r} has no controller for subtask(s) {missing}")
    first: dict[str, int | None] = {s.name: None for s in stages}
    spans: list[SubtaskSpan] = []
    idx, start = 0, 0
    controllers[subtasks[0].name].reset()
    obs = robot.observe()
    step = 0
    success = False
    settle = -1
    while True:
        state = obs.sim
        assert state is not None
        for stage in stages:
            if first[stage.name] is None and state.stages.get(stage.name, False):
                first[stage.name] = step
        while idx < len(subtasks) and subtasks[idx].done(state) and controllers[subtasks[idx].name].settled:
            spans.append(SubtaskSpan(subtasks[idx].name, start, step, True))
            log.debug("subtask %s done at step %d", subtasks[idx].name, step)
            idx, start = idx + 1, step
            if idx < len(subtasks):
                controllers[subtasks[idx].name].reset()
        if task.success(state):
            success = True
            if settle < 0:
                settle = settle_steps
            if settle == 0 and (not finish_motion or controllers[subtasks[-1].name].settled):
                break
            settle = max(settle - 1, 0)
        elif settle >= 0:
            success = False
            settle = -1
        if step >= limit:
            break
        active = subtasks[min(idx, len(subtasks) - 1)].name
        action = controllers[active].act(obs)
        if on_step is not None:
            on_step(step, obs, action, active)
        robot.act(action)
        obs = robot.observe()
        step += 1
    if idx < len(subtasks):
        final = obs.sim
        done = final is not None and subtasks[idx].done(final)
        spans.append(SubtaskSpan(subtasks[idx].name, start, step, bool(done)))
    return ExpertResult(
        task=robot.task_name,
        seed=robot.seed,
        success=success,
        steps=step,
        stages=[StageResult(s.name, first[s.name] is not None, first[s.name]) for s in stages],
        subtasks=spans,
    )
