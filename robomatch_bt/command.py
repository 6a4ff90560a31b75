"""One sentence to a finished task: observe the scene, plan, validate, build, execute, replan.

``run_command`` is what ``robomatch run`` and ``make demo`` call; it is equally usable from
Python (see ``examples/run_command.py``). It wires the layers together and adds nothing to
the 50 Hz loop: visualisation, when asked for, hangs off a ``RecordingRobot`` and the
transition listeners. The planner and the skill library come from ``robomatch_bt.factories``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hardware.interface import Robot
from planners.base import Plan, PlanError, Planner
from planners.spec import AnyNode, tree_to_dict, validate
from skills.library import SkillLibrary

if TYPE_CHECKING:
    from robomatch_bt.executive import FailureContext, RunResult
    from robomatch_bt.transitions import Listener
    from robomatch_bt.viz import RerunSink

log = logging.getLogger(__name__)


@dataclass
class CommandResult:
    """What ``run_command`` did: the plan, the run, the replans and where the logs are."""

    instruction: str
    plan: Plan
    run: RunResult
    replans: list[dict[str, Any]] = field(default_factory=list)
    rerun_file: str | None = None
    plan_seconds: float = 0.0

    @property
    def status(self) -> str:
        return self.run.status

    def exit_code(self) -> int:
        """The command's exit status: 0 success, 1 failure, 130 SIGINT, 143 SIGTERM."""
        return self.run.exit_code()

    def summary(self) -> dict[str, Any]:
        """The JSON object ``robomatch run --json`` prints."""
        run = self.run.summary()
        return {
            "status": self.run.status,
            "reason": self.run.reason,
            "instruction": self.instruction,
            "reasoning": self.plan.reasoning,
            "planner": self.plan.planner,
            "tree": tree_to_dict(self.plan.tree),
            "subtasks": run["subtasks"],
            "replans": len(self.replans),
            "replan_trees": self.replans,
            "ticks": self.run.ticks,
            "sim_time": self.run.sim_time,
            "wall_time": self.run.wall_time,
            "plan_seconds": round(self.plan_seconds, 4),
            "tick_ms": self.run.tick_ms,
            "transitions_file": self.run.transitions_file,
            "rerun_file": self.rerun_file,
        }


def cameras_needed(library: SkillLibrary, asked: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The cameras ``asked`` for plus every camera a learned policy or checker in ``library`` reads."""
    return tuple(dict.fromkeys([*asked, *(cam for skill in library for cam in skill.cameras())]))


def run_command(
    instruction: str,
    robot: Robot,
    library: SkillLibrary,
    planner: Planner,
    *,
    log_dir: str | Path | None = "runs",
    sink: RerunSink | None = None,
    max_seconds: float | None = None,
    max_replans: int = 2,
    camera: str = "cam_high",
    listeners: list[Listener] | None = None,
) -> CommandResult:
    """Plan ``instruction`` from the robot's current ``camera`` view and run it to the end.

    The robot must be connected (and, in simulation, reset). On FAILURE the planner is asked
    for a tree covering the remaining work, at most ``max_replans`` times. Raises ``PlanError``
    when no valid tree can be made (before the robot moves).
    """
    from robomatch_bt.executive import Executive

    obs = robot.observe()
    image = obs.images.get(camera)
    if image is None:
        log.warning("no %s image to plan from; planning from the instruction alone", camera)
    t0 = time.perf_counter()
    plan = planner.plan(instruction, image, library)
    plan_seconds = time.perf_counter() - t0
    tree: AnyNode = validate(plan.tree, library)
    log.info("plan (%s, %.3f s): %s", plan.planner, plan_seconds, plan.reasoning)
    if sink is not None:
        sink.log_plan(instruction, plan.reasoning, tree_to_dict(tree))

    replans: list[dict[str, Any]] = []

    def replan(ctx: FailureContext) -> AnyNode | None:
        img = ctx.observation.images.get(camera) if ctx.observation is not None else image
        try:
            new = planner.plan(instruction, img, library, context=ctx.to_plan_context())
        except PlanError as exc:
            log.warning("replanning failed: %s", exc)
            return None
        replans.append({"after": ctx.reason, "tree": tree_to_dict(new.tree), "reasoning": new.reasoning})
        if sink is not None:
            sink.log_plan(
                instruction, f"Replan {ctx.attempt} after: {ctx.reason}\n\n{new.reasoning}", tree_to_dict(new.tree)
            )
        return new.tree

    listeners = list(listeners or [])
    if sink is not None:
        listeners.append(sink.log_transition)
    executive = Executive(
        robot,
        library,
        log_dir=log_dir,
        replan=replan,
        max_replans=max_replans,
        listeners=listeners,
    )
    result = executive.run(tree, instruction=instruction, max_seconds=max_seconds)
    if sink is not None:
        sink.log_result(result)
        sink.flush()
    return CommandResult(
        instruction=instruction,
        plan=plan,
        run=result,
        replans=replans,
        rerun_file=str(sink.path) if sink is not None and sink.path is not None else None,
        plan_seconds=plan_seconds,
    )
