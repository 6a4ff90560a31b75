"""`robomatch eval`'s judgement of a skill ended by its own checker, on a real MuJoCo transfer_cube:
the checker is right only if the goal still holds while the robot holds its last command."""

from __future__ import annotations

from dataclasses import dataclass, field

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


def attempt(policy: ExpertGrasp, checker: FunctionChecker) -> EpisodeOutcome:
    spec = SkillSpec("grasp_cube", "grasp and lift the cube", arms="right", subtask="grasp_cube")
    job = SkillEvalJob(
        skill=Skill(spec=spec, policy=policy, checker=checker),
        task="transfer_cube",
        cameras=(),
        stop_on="checker",
        hold_steps=HOLD,
    )
    job.setup()
    try:
        outcome, _ = job.run(3)
    finally:
        job.close()
    return outcome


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
