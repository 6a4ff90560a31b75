"""One sentence to a finished task: observe the scene, plan, validate, build, execute, replan.

``run_command`` is what ``robomatch run`` and ``make demo`` call; it is equally usable from
Python (see ``examples/run_command.py``). It wires the layers together and adds nothing to
the 50 Hz loop: visualisation, when asked for, hangs off a ``RecordingRobot`` and the
transition listeners.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hardware.interface import Robot
from planners.base import Plan, PlanError, Planner
from planners.spec import AnyNode, tree_to_dict, validate
from skills.base import Skill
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


def make_planner(name: str, vlm_url: str | None = None, vlm_model: str | None = None) -> Planner:
    """A planner by name: ``offline`` (embedded, no network) or ``vlm`` (OpenAI-compatible server)."""
    if name == "offline":
        from planners.offline import OfflinePlanner

        return OfflinePlanner()
    if name == "vlm":
        from planners.vlm import VLMPlanner

        return VLMPlanner(base_url=vlm_url, model=vlm_model)
    raise PlanError(f"unknown planner {name!r}; valid planners: offline, vlm")


def load_library(
    skills: str,
    task: str | None = None,
    sim_checkers: bool = False,
    backend: str | None = None,
    plugins: Sequence[str] = (),
) -> SkillLibrary:
    """``sim-experts`` for the scripted experts, or a directory of trained skills (``trained``
    is the repository's committed skills).

    Trained skills replace the experts of the same name; skills no trained policy covers stay
    the experts, so a partially trained library still runs the whole task in simulation. A
    trained skill with a learned checker is ended by that checker, as on a real robot, so a
    task whose skills are all trained runs with no scripted expert in the loop. With
    ``sim_checkers`` (a diagnostic) every trained skill is ended by the simulator's
    ground-truth predicate instead, which measures the policies alone; a trained skill
    without a learned checker always is. ``backend`` is the learned policies' inference engine
    (``eager``, ``openvino``, ``compile``; default: each skill's own choice). The skills of
    ``plugins`` (``MODULE:CALLABLE``) and of installed ``robomatch.skills`` entry points are
    added last; a name clash is a ``PluginError`` naming both sources.
    """
    from skills.plugins import add_plugins

    library = _base_library(skills, task, sim_checkers, backend)
    return add_plugins(library, plugins, base=f"--skills {skills}")


def _base_library(skills: str, task: str | None, sim_checkers: bool, backend: str | None) -> SkillLibrary:
    if skills == "sim-experts":
        return SkillLibrary.sim_experts([task] if task else None)
    path = Path(skills)
    if not path.is_dir():
        raise FileNotFoundError(f"--skills must be 'sim-experts' or a directory of trained skills; {path} is neither")
    trained = SkillLibrary.from_directory(path, **({"backend": backend} if backend else {}))
    if task is None:
        return trained
    library = SkillLibrary.sim_experts([task])
    for skill in trained:
        if skill.name in library and (sim_checkers or skill.meta.get("checker") != "learned"):
            expert = library.get(skill.name)
            skill = Skill(
                spec=skill.spec, policy=skill.policy, checker=expert.checker, meta={**skill.meta, "checker": "sim"}
            )
        library.add(skill, replace=True)
    return library


def cameras_needed(library: SkillLibrary, asked: tuple[str, ...] = ()) -> tuple[str, ...]:
    """The cameras ``asked`` for plus every camera a learned policy or checker in ``library`` reads."""
    cameras = list(asked)
    for skill in library:
        wanted = list(skill.meta.get("cameras", []) or [])
        checker_cfg = getattr(skill.checker, "cfg", None)
        if checker_cfg is not None and getattr(checker_cfg, "camera", None):
            wanted.append(checker_cfg.camera)
        for cam in wanted:
            if cam not in cameras:
                cameras.append(str(cam))
    return tuple(cameras)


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
