"""clean_trash: seeded layout, stage predicates, the scripted expert, and each controller on its own."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from hardware.interface import DT, Action
from hardware.sim import model as rm
from hardware.sim.robot import SimRobot, SimSnapshot
from hardware.sim.rollout import rollout_expert
from hardware.sim.tasks.clean_trash import BIN_HEIGHT, CleanTrash

STAGES = ["Grasp", "Move", "Throw", "Back"]
SUBTASKS = ["grasp_trash", "move_to_bin", "throw_trash", "return_to_start"]


@pytest.fixture(scope="module")
def robot() -> SimRobot:
    return SimRobot("clean_trash", seed=0, render=False)


def test_layout_is_seeded_and_bin_far_enough(robot: SimRobot) -> None:
    seen = set()
    for seed in range(6):
        state = robot.reset(seed).sim
        trash = state.object_poses["trash"]
        bin_pos = state.extras["bin_pos"]
        assert math.hypot(bin_pos[0], bin_pos[1]) >= 1.5
        # behind the robot, always on its left: at the start no camera sees it, so the side is fixed
        assert bin_pos[0] < 0 and bin_pos[1] > 0
        assert trash[2] == pytest.approx(rm.TABLE_HEIGHT + 0.03)
        assert rm.TABLE_EDGE_X < trash[0] < rm.TABLE_EDGE_X + 0.6 and trash[1] < 0  # right arm's side of the table
        seen.add((round(float(trash[0]), 6), round(float(bin_pos[1]), 6)))
        again = robot.reset(seed).sim
        np.testing.assert_array_equal(again.object_poses["trash"], trash)
    assert len(seen) == 6


def test_stage_predicates_false_at_reset(robot: SimRobot) -> None:
    for seed in range(4):
        state = robot.reset(seed).sim
        assert [state.stages[s] for s in STAGES] == [False] * 4
        assert not any(state.stages[s] for s in SUBTASKS[:3])
        assert state.stages["return_to_start"]  # its checker is "base at the start pose", true before leaving
        assert not CleanTrash().success(state)


@pytest.mark.parametrize("seed", [0, 7])
def test_expert_succeeds_with_stages_in_order(robot: SimRobot, seed: int) -> None:
    robot.reset(seed)
    result = rollout_expert(robot)
    assert result.success, result.to_dict()
    assert [s.name for s in result.stages] == STAGES
    steps = [s.step for s in result.stages]
    assert all(s.success for s in result.stages) and steps == sorted(steps) and steps[0] > 0
    assert [s.name for s in result.subtasks] == SUBTASKS and all(s.done for s in result.subtasks)
    assert result.steps < 1500
    final = robot.observe()
    trash = final.sim.object_poses["trash"]
    bin_pos = final.sim.extras["bin_pos"]
    assert abs(trash[0] - bin_pos[0]) < 0.18 and abs(trash[1] - bin_pos[1]) < 0.18 and trash[2] < BIN_HEIGHT
    assert math.hypot(*final.base_pose[:2]) < 0.1


def test_each_controller_alone_from_the_previous_ones_end_state(robot: SimRobot) -> None:
    """Snapshot the state at every subtask boundary, then run a fresh controller alone from it."""
    task = robot.task
    snaps: dict[str, SimSnapshot] = {}

    def mark(step: int, obs: object, action: object, name: str) -> None:
        if name not in snaps:
            snaps[name] = robot.snapshot()

    robot.reset(3)
    assert rollout_expert(robot, on_step=mark).success
    assert list(snaps) == SUBTASKS
    fresh = SimRobot("clean_trash", seed=3, render=False)
    for sub in task.subtasks():
        obs = fresh.restore(snaps[sub.name])
        assert not sub.done(obs.sim)
        controller = CleanTrash().controllers()[sub.name]  # fresh: plans from what it finds
        limit = int(sub.timeout_s / DT)
        for _ in range(limit):
            fresh.act(controller.act(obs))
            obs = fresh.observe()
            if sub.done(obs.sim):
                break
        assert sub.done(obs.sim), f"{sub.name} did not finish alone within {limit} steps"


def test_grasp_controller_recovers_when_started_with_a_closed_gripper(robot: SimRobot) -> None:
    """A skill may start from any state: here the right gripper starts closed."""
    obs = robot.reset(11)
    closed = obs.qpos.copy()
    closed[13] = 0.0

    for _ in range(30):
        robot.act(Action(qpos=closed))
    obs = robot.observe()
    assert obs.qpos[13] < 0.2
    sub = robot.task.subtasks()[0]
    controller = robot.task.controllers()[sub.name]
    for _ in range(int(sub.timeout_s / DT)):
        robot.act(controller.act(obs))
        obs = robot.observe()
        if sub.done(obs.sim):
            break
    assert sub.done(obs.sim)
