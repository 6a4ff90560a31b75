"""A diverged simulation fails loudly instead of silently teleporting the robot to its default pose."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.interface import Action, Observation
from hardware.sim import SimRobot, SimulationDiverged
from hardware.sim.tasks import available_task_names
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


@pytest.mark.parametrize("task", available_task_names())
def test_random_actions_from_the_action_space_never_diverge(task: str) -> None:
    """The short form of benchmarks/random_actions.py (10,000 steps per task there).

    Before the servos had rotor inertia, one random action in about ten diverged within 2-17
    control steps (first at step 2 with this seed, on every task). What insertion still has is
    rarer than one in 5,000 steps (see the xfail below).
    """
    from hardware.sim.gym import RoboMatchEnv

    env = RoboMatchEnv(task, cameras=())
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(300):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs)
        if terminated or truncated:
            env.reset()
    env.close()


def test_full_range_target_jumps_keep_the_arms_bounded() -> None:
    """Every joint commanded from one end of its range to the other each control step, base full reverse."""
    robot = SimRobot("transfer_cube", seed=0, render=False)
    lo, hi = np.array(robot.spec.joint_lower), np.array(robot.spec.joint_upper)
    fastest = 0.0
    for k in range(60):
        far = k % 2 == 0
        robot.act(Action(qpos=hi if far else lo, base_vel=np.array([0.5, 1.0]) * (1.0 if far else -1.0)))
        fastest = max(fastest, float(np.max(np.abs(robot.observe().qvel))))
    assert fastest < 100.0  # rad/s (1/s for the grippers); ~40 measured, NaN before the armature


def test_a_thin_object_tumbling_in_the_air_does_not_spin_up() -> None:
    """Insertion's peg knocked into the air spinning at 500 rad/s (no gravity, no contact).

    This is how insertion diverged under random actions (9 in 50,000 steps): semi-implicit Euler
    spins a thin tumbling body up (the same peg stepped by bare ``mj_step`` reaches 10^8 rad/s and
    diverges within 80 control steps). ``SimRobot`` limits free objects' spin to ``MAX_SPIN``.
    """
    from hardware.sim.robot import MAX_SPIN

    robot = SimRobot("insertion", seed=0, render=False)
    m, d = robot.model, robot.data
    m.opt.gravity[:] = 0.0
    joint = m.joint("peg_joint")
    q, v = int(joint.qposadr[0]), int(joint.dofadr[0])
    d.qpos[q : q + 3] = (3.0, 3.0, 3.0)  # far from everything
    d.qvel[v + 3 : v + 6] = 500.0 * np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    hold = Action(qpos=robot.observe().qpos, base_vel=np.zeros(2))
    for _ in range(250):
        robot.act(hold)  # would raise SimulationDiverged
        assert np.linalg.norm(d.qvel[v + 3 : v + 6]) <= MAX_SPIN + 1e-9
    assert robot.spin_limited > 0
    assert np.allclose(d.qpos[q : q + 3], (3.0, 3.0, 3.0), atol=1e-6)  # its flight is untouched
    robot.disconnect()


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
