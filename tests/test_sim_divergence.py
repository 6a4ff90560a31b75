"""A diverged simulation fails loudly instead of silently teleporting the robot to its default pose."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.interface import Action, Observation
from hardware.sim import SimRobot, SimulationDiverged
from robomatch_bt.compose import skill
from robomatch_bt.executive import Executive
from robomatch_bt.testing import make_skill
from skills.library import SkillLibrary


def _poison(robot: SimRobot) -> None:
    robot.data.qvel[robot.model.joint("right_elbow").dofadr[0]] = np.nan


def test_act_raises_when_physics_diverges() -> None:
    robot = SimRobot("transfer_cube", seed=0, render=False)
    obs = robot.observe()
    _poison(robot)
    with pytest.raises(SimulationDiverged, match="diverged"):
        robot.act(Action(qpos=obs.qpos))


def test_the_executive_reports_divergence_as_failure_and_stops() -> None:
    robot = SimRobot("transfer_cube", seed=0, render=False)

    def act(obs: Observation) -> Action:
        if robot.step_count == 5:
            _poison(robot)
        return Action(qpos=obs.qpos.copy())

    library = SkillLibrary([make_skill("wobble", act=act)])
    with robot:
        result = Executive(robot, library).run(skill("wobble"))
    assert result.status == "FAILURE"
    assert "diverged" in result.reason
