"""The teleoperation session: in simulation with the expert-driven cockpit, and its exit paths."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from hw_fixtures import make_obs

from hardware.episodes import EpisodeReader, list_episodes
from hardware.interface import START_ARM_QPOS, Action, Observation, RobotBase, RobotSpec
from hardware.teleop.devices import LeaderReading, PedalReading
from hardware.teleop.mapping import leader_gripper_joint
from hardware.teleop.session import StartupTimeout, TeleopSession

os.environ.setdefault("MUJOCO_GL", "egl")


class CountingRobot(RobotBase):
    """A minimal in-memory robot that records what it was told (for exit-path checks)."""

    def __init__(self, observe_s: float = 0.0, wall_clock: bool = False) -> None:
        self.observe_s = observe_s
        self.wall_clock = wall_clock
        self.rng = np.random.default_rng(0)
        self.steps = 0
        self.actions: list[Action] = []
        self.stops = 0

    @property
    def spec(self) -> RobotSpec:
        return RobotSpec(camera_names=())

    def connect(self) -> None:
        pass

    def observe(self) -> Observation:
        self.steps += 1
        if self.observe_s:
            time.sleep(self.observe_s)
        obs = make_obs(self.steps, self.rng)
        if self.wall_clock:
            obs.t = time.monotonic()
        return obs

    def act(self, action: Action) -> None:
        self.actions.append(action)

    def stop(self) -> None:
        self.stops += 1

    def disconnect(self) -> None:
        pass


class ScriptedLeader:
    """Leader arms at the start pose; grippers closed after ``close_after`` reads; may fail at read N."""

    def __init__(self, close_after: int = 2, fail_at: int | None = None) -> None:
        self.reads = 0
        self.close_after = close_after
        self.fail_at = fail_at
        self.connected = False

    def connect(self) -> None:
        self.connected = True

    def read(self) -> LeaderReading:
        self.reads += 1
        if self.fail_at is not None and self.reads >= self.fail_at:
            raise OSError("leader arm unplugged")
        j = np.stack([START_ARM_QPOS, START_ARM_QPOS]).copy()
        g = 0.0 if self.reads > self.close_after else 1.0
        j[:, 6] = leader_gripper_joint(g)
        return LeaderReading(j, float(self.reads))

    def disconnect(self) -> None:
        self.connected = False


class ScriptedPedals:
    def __init__(self, presses: set[int], stale_from: int | None = None) -> None:
        self.n = 0
        self.presses = presses
        self.stale_from = stale_from

    def connect(self) -> None:
        pass

    def read(self) -> PedalReading:
        self.n += 1
        age = 1.0 if self.stale_from is not None and self.n >= self.stale_from else 0.0
        pitch = 0.0 if self.n == 1 else math.radians(25)  # resting at calibration, then pressed
        return PedalReading(pitch, 0.0, age, age, self.n in self.presses)

    def disconnect(self) -> None:
        pass


def test_teleop_session_in_simulation_records_an_episode_with_marks(tmp_path: Path) -> None:
    from hardware.sim.robot import SimRobot
    from hardware.teleop.devices import SimLeader

    with SimRobot("transfer_cube", seed=0, cameras=("cam_high",), image_size=(48, 64)) as robot:
        cockpit = SimLeader(robot.task)
        session = TeleopSession(
            robot,
            cockpit,
            cockpit.pedal_device(),
            tmp_path,
            task="transfer_cube",
            realtime=False,
            marks=[cockpit.poll_mark],
        )
        [result] = session.run(1, max_steps=800)
    assert result.stopped_by == "finished" and cockpit.success
    assert [p.name for p in list_episodes(tmp_path)] == ["episode_000000.hdf5"]
    with EpisodeReader(result.path) as r:  # type: ignore[arg-type]
        names = [s.name for s in robot.task.subtasks()]
        assert [m[0] for m in r.marks] == names
        assert r.marks[-1][1] == len(r) - 1
        assert r.segments()[0][1] == 0 and r.segments()[1][1] == r.marks[0][1] + 1
        assert r.images("cam_high").shape == (len(r), 48, 64, 3)
        assert r.meta["mean_rate_hz"] == pytest.approx(50.0) and not r.meta["low_rate"]
        assert r.meta["sim"] is True and r.meta["spec"].camera_names == ("cam_high",)
        # the recorded actions went through the leader mapping: grippers normalised in [0, 1]
        assert r.action[:, [6, 13]].min() >= 0.0 and r.action[:, [6, 13]].max() <= 1.0
        assert np.abs(np.diff(r.qpos[:, 0])).max() < 0.2  # a smooth arm, not a jump


def test_startup_moves_to_the_start_pose_and_waits_for_the_gesture(tmp_path: Path) -> None:
    robot, leader = CountingRobot(), ScriptedLeader(close_after=5)
    session = TeleopSession(
        robot,
        leader,
        None,
        tmp_path,
        task="t",
        realtime=False,
        start_steps=10,
        should_stop=lambda: len(robot.actions) >= 13,
    )
    result = session.record_episode()
    np.testing.assert_allclose(robot.actions[9].qpos, np.concatenate([START_ARM_QPOS, START_ARM_QPOS]))
    assert leader.reads >= 6  # it read until both grippers closed
    assert result.stopped_by == "operator" and result.steps == 3 and robot.stops >= 1


def test_startup_gesture_timeout_is_clear_and_stops_the_robot(tmp_path: Path) -> None:
    robot = CountingRobot()
    session = TeleopSession(
        robot,
        ScriptedLeader(close_after=10**9),
        None,
        tmp_path,
        task="t",
        realtime=True,
        start_steps=1,
        startup_timeout_s=0.1,
    )
    with pytest.raises(StartupTimeout, match="both leader grippers must be closed"):
        session.record_episode()
    assert robot.stops >= 1 and list(tmp_path.iterdir()) == []


def test_pedal_button_marks_and_stale_pedals_zero_the_base(tmp_path: Path) -> None:
    robot = CountingRobot()
    pedals = ScriptedPedals(presses={5, 6, 12}, stale_from=15)  # 5-6 is one press (edge)
    session = TeleopSession(
        robot,
        ScriptedLeader(close_after=0),
        pedals,
        tmp_path,
        task="t",
        realtime=False,
        subtask_names=["reach", "grasp"],
        should_stop=lambda: pedals.n >= 20,
    )
    result = session.record_episode(startup=False)
    assert [m[0] for m in result.marks] == ["reach", "grasp"]
    # read 1 calibrates; step k reads pedal k + 1: the press at read 5 marks after step 3 was added
    assert [m[1] for m in result.marks] == [2, 9]
    with EpisodeReader(result.path) as r:  # type: ignore[arg-type]
        v = r.base_action[:, 0]
    assert v[:12].max() > 0.0 and np.all(np.diff(v[:12]) >= 0)  # ramps up (low-pass + slew)
    assert np.all(v[13:] == 0.0)  # stale pedal data: zero base command


def test_every_exit_path_stops_the_robot_and_keeps_a_partial(tmp_path: Path) -> None:
    robot = CountingRobot()
    leader = ScriptedLeader(close_after=0, fail_at=8)
    session = TeleopSession(robot, leader, None, tmp_path, task="t", realtime=False)
    with pytest.raises(OSError, match="unplugged"):
        session.run(1)
    assert robot.stops >= 1 and not leader.connected
    assert list_episodes(tmp_path) == []
    assert [p.name for p in tmp_path.iterdir()] == ["episode_000000.hdf5.partial"]


@pytest.mark.parametrize(("observe_s", "low"), [(0.0, False), (0.035, True)])
def test_realtime_session_keeps_50_hz_or_flags_the_episode(tmp_path: Path, observe_s: float, low: bool) -> None:
    robot = CountingRobot(observe_s=observe_s, wall_clock=True)
    session = TeleopSession(
        robot,
        ScriptedLeader(close_after=0),
        None,
        tmp_path,
        task="t",
        realtime=True,
        should_stop=lambda: len(robot.actions) >= 25,
    )
    result = session.record_episode(startup=False)
    with EpisodeReader(result.path) as r:  # type: ignore[arg-type]
        assert r.meta["low_rate"] is low
        if low:
            assert r.meta["mean_rate_hz"] < 42.0 and result.overruns > 10
        else:
            assert 42.0 <= r.meta["mean_rate_hz"] <= 52.0
