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


def test_rendering_first_then_loading_a_learned_policy_does_not_crash() -> None:
    """torchvision pulls in Triton, whose native library used to segfault after an EGL context existed."""
    import os
    import subprocess
    import sys

    code = (
        "from hardware.sim.robot import SimRobot\n"
        "r = SimRobot('transfer_cube', render=True)\n"
        "assert r.observe().images['cam_high'].shape == (240, 320, 3)\n"
        "import torchvision.models\n"
        "print('ok')\n"
    )
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-1500:]
