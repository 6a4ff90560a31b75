"""`robomatch eval`'s judgement of a skill ended by its own checker, on a real MuJoCo transfer_cube:
the checker is right only if the goal still holds while the robot holds its last command."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from hardware.interface import Action, Observation
from hardware.sim.tasks.expert import CLOSED
from hardware.sim.tasks.transfer_cube import GraspCube, right_lift
from robomatch_bt.testing import FunctionChecker
from skills.base import NoArgs, Policy, Skill, SkillSpec
from skills.evaluate import EpisodeOutcome, SkillEvalJob

HOLD = 25  # half a second: long enough for a released cube to land


@dataclass
class ExpertGrasp(Policy):
    """The scripted grasp; with ``lower_after`` it sends the arm back to its pinch pose once the
    cube has been lifted for that many observations (a policy that puts the cube down just as its
    checker fires)."""

    lower_after: int | None = None
    _ctrl: GraspCube = field(default_factory=GraspCube)
    _lifted: int = 0
    _pinch: Action | None = None

    def reset(self, args: NoArgs) -> None:
        self._ctrl.reset()
        self._lifted, self._pinch = 0, None

    def act(self, obs: Observation) -> Action:
        assert obs.sim is not None
        self._lifted = self._lifted + 1 if right_lift(obs.sim) else 0
        action = self._ctrl.act(obs)
        if self._pinch is None and action.qpos[13] <= CLOSED + 1e-9:
            self._pinch = action  # the first fully closed command: at the cube, on the table
        if self.lower_after is not None and self._lifted >= self.lower_after and self._pinch is not None:
            return self._pinch
        return action


def fires_after(n: int) -> FunctionChecker:
    """A checker that says done at the ``n``-th consecutive observation with the cube lifted."""
    seen = [0]

    def check(obs: Observation) -> bool:
        assert obs.sim is not None
        seen[0] = seen[0] + 1 if right_lift(obs.sim) else 0
        return seen[0] >= n

    return FunctionChecker(check)


def run_seed_3(job: SkillEvalJob) -> EpisodeOutcome:
    """One attempt of ``job`` on seed 3, its worker set up and closed around it."""
    job.setup()
    try:
        outcome, _ = job.run(3)
    finally:
        job.close()
    return outcome


def attempt(policy: ExpertGrasp, checker: FunctionChecker) -> EpisodeOutcome:
    spec = SkillSpec("grasp_cube", "grasp and lift the cube", arms="right", subtask="grasp_cube")
    job = SkillEvalJob(
        skill=Skill(spec=spec, policy=policy, checker=checker),
        task="transfer_cube",
        cameras=(),
        stop_on="checker",
        hold_steps=HOLD,
    )
    return run_seed_3(job)


def test_a_checker_that_fires_on_a_held_lift_is_a_success_it_agrees_with() -> None:
    o = attempt(ExpertGrasp(), fires_after(2))
    assert o.checker_said_done and o.checker_truth
    assert o.success and o.reached and o.checker_agrees
    assert o.truth_step is not None and o.truth_step - o.checker_step == HOLD - 2


def test_a_checker_that_fires_as_the_policy_puts_the_cube_down_is_a_false_success() -> None:
    """The goal is true at the step the checker fires, but the cube falls while the robot holds
    its last command (back down to the table): not a success, and the checker is wrong on a failure."""
    o = attempt(ExpertGrasp(lower_after=1), fires_after(2))
    assert o.checker_said_done and o.checker_truth  # the lift was true when it fired
    assert not o.success and not o.reached
    assert o.checker_agrees is False


def handover_after(prefix: Skill) -> EpisodeOutcome:
    """The scripted hand-over, started where ``prefix`` (a grasp skill) hands over in a tree."""
    from skills.sim_experts import sim_expert_library

    job = SkillEvalJob(
        skill=sim_expert_library(["transfer_cube"]).get("handover_cube"),
        task="transfer_cube",
        cameras=(),
        stop_on="truth",
        prefix=(prefix,),
    )
    return run_seed_3(job)


def grasp_skill(checker: FunctionChecker, timeout_s: float = 6.0) -> Skill:
    spec = SkillSpec("grasp_cube", "grasp", arms="right", subtask="grasp_cube", timeout_s=timeout_s)
    return Skill(spec=spec, policy=ExpertGrasp(), checker=checker)


def test_a_prefix_of_skills_hands_over_when_its_checker_says_done() -> None:
    """As in a tree, the grasp skill ends when its own checker fires (two lifted observations,
    long before the expert's prefix would stop), and the next skill starts from there."""
    fired_at: list[int] = []
    seen = [0]

    def check(obs: Observation) -> bool:
        assert obs.sim is not None
        seen[0] = seen[0] + 1 if right_lift(obs.sim) else 0
        if seen[0] >= 2:
            fired_at.append(round(obs.t / 0.02))
        return seen[0] >= 2

    o = handover_after(grasp_skill(FunctionChecker(check)))
    assert o.prefix_ok
    assert len(fired_at) == 1  # the prefix stopped at the checker's first "done"
    assert o.success and o.reached


def test_a_prefix_skill_whose_checker_never_fires_leaves_the_seed_uncounted() -> None:
    o = handover_after(grasp_skill(FunctionChecker(lambda obs: False), timeout_s=0.4))
    assert not o.prefix_ok and not o.success and o.steps == 0


def test_a_prefix_for_the_wrong_subtask_is_refused() -> None:
    import pytest

    from skills.sim_experts import sim_expert_library

    job = SkillEvalJob(
        skill=sim_expert_library(["transfer_cube"]).get("handover_cube"),
        task="transfer_cube",
        cameras=(),
        prefix=(sim_expert_library(["transfer_cube"]).get("handover_cube"),),
    )
    with pytest.raises(ValueError, match="prefix skills cover"):
        job.setup()
    job.close()


def test_prefix_skill_dirs_finds_each_earlier_subtask_and_names_a_missing_one(tmp_path: Path) -> None:
    import json

    import pytest

    from skills.library import prefix_skill_dirs

    subtasks = ["grasp_cube", "handover_cube"]
    for name in subtasks:
        (tmp_path / name).mkdir()
        (tmp_path / name / "skill.json").write_text(json.dumps({"task": "transfer_cube", "subtask": name}))
    assert prefix_skill_dirs(tmp_path, "transfer_cube", subtasks, "handover_cube") == [tmp_path / "grasp_cube"]
    assert prefix_skill_dirs(tmp_path, "transfer_cube", subtasks, "grasp_cube") == []
    (tmp_path / "grasp_cube" / "skill.json").unlink()
    with pytest.raises(FileNotFoundError, match="grasp_cube"):
        prefix_skill_dirs(tmp_path, "transfer_cube", subtasks, "handover_cube")


@dataclass
class FarTarget(Policy):
    """Commands the right shoulder 1 rad away from where it is: a chunk's far first target."""

    def reset(self, args: NoArgs) -> None:
        pass

    def act(self, obs: Observation) -> Action:
        q = obs.qpos.copy()
        q[7] += 1.0
        return Action(qpos=q)


def test_an_evaluated_skill_is_limited_by_the_executives_safety_filter() -> None:
    """Evaluation sends what a tree would: a far target is approached at the filter's step limit."""
    from hardware.safety import DEFAULT_MAX_JOINT_STEP

    spec = SkillSpec("grasp_cube", "grasp", arms="right", subtask="grasp_cube", timeout_s=0.2)
    job = SkillEvalJob(
        skill=Skill(spec=spec, policy=FarTarget(), checker=FunctionChecker(lambda obs: False)),
        task="transfer_cube",
        cameras=(),
        timeout_s=0.2,
    )
    job.setup()
    sent: list[np.ndarray] = []
    act = job._robot.act
    job._robot.act = lambda a: (sent.append(a.qpos.copy()), act(a))[1]  # type: ignore[method-assign]
    try:
        job.run(3)
    finally:
        job.close()
    steps = np.abs(np.diff(np.asarray(sent), axis=0))
    assert len(sent) == 10
    assert steps[:, 7].max() == pytest.approx(DEFAULT_MAX_JOINT_STEP)
    assert steps.max() <= DEFAULT_MAX_JOINT_STEP + 1e-9
