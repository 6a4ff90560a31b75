"""The gymnasium wrapper: registration per task, spaces, stage reward, termination."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")

import hardware.sim.gym as rgym  # noqa: E402
from hardware.sim.tasks import TaskUnavailableError, task_names  # noqa: E402


def test_every_registered_task_has_an_env_id() -> None:
    ids = rgym.register_envs()
    assert "RoboMatch/CleanTrash-v0" in ids and "RoboMatch/TransferCube-v0" in ids
    assert len(ids) == len(task_names())
    for eid in ids:
        assert eid in gym.registry


def test_env_spaces_and_observations_match() -> None:
    env = gym.make("RoboMatch/CleanTrash-v0", image_size=(32, 40))
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert obs["images"]["cam_high"].shape == (32, 40, 3)
    assert env.action_space.shape == (16,)
    assert env.action_space.high[6] == 1.0 and env.action_space.low[6] == 0.0
    assert env.action_space.high[14] == pytest.approx(0.5)
    assert info["stages"]["Grasp"] is False
    obs2, reward, terminated, truncated, _ = env.step(np.concatenate([obs["qpos"], [0.0, 0.0]]))
    assert env.observation_space.contains(obs2)
    assert reward == 0.0 and not terminated and not truncated
    again, _ = env.reset(seed=1)
    np.testing.assert_array_equal(again["qpos"], obs["qpos"])
    env.close()


def test_expert_actions_earn_stage_rewards_and_terminate() -> None:
    env = gym.make("RoboMatch/CleanTrash-v0", cameras=(), max_steps=1500)
    obs, info = env.reset(seed=2)
    assert "images" not in obs
    robot = env.unwrapped.robot
    task = robot.task
    subtasks = task.subtasks()
    controllers = task.controllers()
    idx, rewards, terminated, truncated = 0, [], False, False
    raw = robot.observe()
    while not (terminated or truncated):
        while idx < len(subtasks) - 1 and subtasks[idx].done(raw.sim):
            idx += 1
        action = controllers[subtasks[idx].name].act(raw).vector()
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        raw = robot.observe()
    assert terminated and not truncated
    assert rewards[-1] == 4.0 and rewards == sorted(rewards)
    env.close()


def test_info_is_plain_data_from_which_the_sim_state_can_be_rebuilt() -> None:
    env = gym.make("RoboMatch/TransferCube-v0", cameras=())
    obs, info = env.reset(seed=3)
    assert "sim" not in info
    assert set(info) == {"stages", "reached", "step", "object_poses", "contacts", "extras"}
    live = env.unwrapped.sim_state
    assert info["contacts"] == sorted(live.contacts)
    np.testing.assert_array_equal(info["object_poses"]["cube"], live.object_poses["cube"])
    assert info["object_poses"]["cube"] is not live.object_poses["cube"]
    rebuilt = rgym.sim_state_from_info(info)
    task = env.unwrapped.robot.task
    assert rebuilt.contacts == live.contacts and rebuilt.stages == live.stages
    assert task.success(rebuilt) == task.success(live)
    assert all(stage.predicate(rebuilt) == stage.predicate(live) for stage in task.stages())
    env.close()


def test_plain_copies_nested_values_and_sorts_sets() -> None:
    arr = np.arange(3.0)
    value = {"a": arr, "b": [np.float64(1.5), (arr, "x")], "c": {("q", "r"), ("a", "b")}, "d": np.int64(2)}
    out = rgym.plain(value)
    assert out["a"] is not arr and out["b"][1][0] is not arr
    np.testing.assert_array_equal(out["b"][1][0], arr)
    assert type(out["b"][0]) is float and type(out["d"]) is int
    assert out["c"] == [("a", "b"), ("q", "r")]


def test_observation_bounds_are_finite_and_hold_the_start_state() -> None:
    env = gym.make("RoboMatch/Insertion-v0", cameras=())
    obs, _ = env.reset(seed=0)
    for name, box in env.observation_space.spaces.items():
        assert np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high)), name
    assert env.observation_space["base_pose"].high[2] == pytest.approx(np.pi)
    assert env.observation_space.contains(obs)
    env.close()


def test_render_returns_a_fresh_frame() -> None:
    env = gym.make("RoboMatch/TransferCube-v0", image_size=(24, 32), render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame is not None and frame.shape == (24, 32, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, obs["images"]["cam_high"])
    assert not np.shares_memory(frame, obs["images"]["cam_high"])
    env.close()


def test_truncates_after_max_steps() -> None:
    env = gym.make("RoboMatch/CleanTrash-v0", cameras=(), max_steps=3)
    obs, _ = env.reset(seed=0)
    hold = np.concatenate([obs["qpos"], [0.0, 0.0]])
    flags = [env.step(hold)[3] for _ in range(3)]
    assert flags == [False, False, True]
    env.close()


def test_unwritten_task_fails_clearly_when_made(monkeypatch: pytest.MonkeyPatch) -> None:
    from hardware.sim import tasks

    monkeypatch.setitem(tasks.TASKS, "ghost_task", "hardware.sim.tasks.ghost_task:Ghost")
    rgym.register_envs()
    with pytest.raises(TaskUnavailableError):
        gym.make("RoboMatch/GhostTask-v0")
