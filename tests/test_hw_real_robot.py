"""RealRobot.from_config against the emulators (pty servos, virtual CAN, WT901 pty, fake cameras)."""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hw_fixtures import wait_for

from hardware.interface import Action, Robot
from hardware.kinematics import arm_fk
from hardware.real.config import ConfigError, load_config
from hardware.real.dynamixel import DynamixelError
from hardware.real.emulators.camera import FakeCameraSource
from hardware.real.emulators.dynamixel import DynamixelChainEmulator, EmulatedServo
from hardware.real.emulators.imu import Wt901Emulator
from hardware.real.emulators.tracer import TracerEmulator
from hardware.real.robot import RealRobot, RobotFaultError
from hardware.real.tracer import TracerError

ROOT = Path(__file__).resolve().parents[1]
_channels = itertools.count()


@pytest.fixture
def rig() -> Iterator[dict[str, Any]]:
    channel = f"robot-test-{next(_channels)}"
    with (
        DynamixelChainEmulator.interbotix_arm("follower") as left,
        DynamixelChainEmulator.interbotix_arm("follower") as right,
        TracerEmulator(channel=channel) as base,
        Wt901Emulator(rate_hz=100) as imu_l,
        Wt901Emulator(rate_hz=100) as imu_r,
    ):
        cfg = {
            "version": 1,
            "arms": {"left": {"port": left.port, "latency_ms": 60}, "right": {"port": right.port, "latency_ms": 60}},
            "base": {"channel": channel, "interface": "virtual"},
            "ee_imus": {"left": {"port": imu_l.port}, "right": {"port": imu_r.port}},
            "cameras": {"cam_high": {"source": 0}, "cam_left_wrist": {"source": 1}},
            "image_shape": [48, 64],
        }
        yield {"cfg": cfg, "left": left, "right": right, "base": base, "imu_l": imu_l, "imu_r": imu_r}


def write(tmp_path: Path, cfg: dict[str, Any]) -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def test_example_config_is_valid() -> None:
    cfg = load_config(ROOT / "examples" / "real_robot.yaml")
    assert cfg.arms["left"].port.startswith("/dev/") and cfg.base is not None and cfg.cockpit is not None
    assert set(cfg.cameras) == {"cam_high", "cam_left_wrist", "cam_right_wrist"}


def test_robot_observes_acts_and_stops(tmp_path: Path, rig: dict[str, Any]) -> None:
    cams = FakeCameraSource(shape=(48, 64), fps=100)
    robot = RealRobot.from_config(write(tmp_path, rig["cfg"]), capture_factory=cams.open)
    assert isinstance(robot, Robot)
    assert robot.spec.camera_names == ("cam_high", "cam_left_wrist") and robot.spec.image_shape == (48, 64)
    with robot:
        obs = robot.observe()
        assert obs.qpos.shape == (14,) and obs.images["cam_high"].shape == (48, 64, 3)
        np.testing.assert_allclose(obs.ee_quat, [[1, 0, 0, 0], [1, 0, 0, 0]], atol=1e-3)
        target = obs.qpos.copy()
        target[0] += 0.05  # within one step's limit
        target[13] = 0.0  # close the right gripper
        # a control loop (the base moves only while it is commanded): at least 0.15 s, then until the
        # base's 50 Hz feedback shows the command (a loaded machine may delay the first frames)
        start = time.monotonic()
        while True:
            robot.act(Action(qpos=target, base_vel=np.array([0.2, 0.0])))
            time.sleep(0.02)
            obs2 = robot.observe()
            elapsed = time.monotonic() - start
            if (elapsed > 0.15 and abs(obs2.base_vel[0] - 0.2) < 1e-3) or elapsed > 3.0:
                break
        assert obs2.qpos[0] == pytest.approx(target[0], abs=0.003)
        assert obs2.qpos[13] == pytest.approx(0.0, abs=0.003)
        # the end-effector pose follows the measured joints, by the same kinematics as the sim
        moved = obs2.ee_pose["left"].pos - obs.ee_pose["left"].pos
        assert np.linalg.norm(moved) > 0.01  # the waist turned 0.05 rad
        np.testing.assert_allclose(obs2.ee_pose["left"].pos, arm_fk("left", obs2.qpos[:6]).pos)
        assert obs2.base_vel[0] == pytest.approx(0.2, abs=1e-3)
        big = obs2.qpos.copy()
        big[1] += 1.0
        robot.act(Action(qpos=big))
        assert robot.observe().qpos[1] == pytest.approx(obs2.qpos[1] + np.radians(5), abs=0.003)  # step limit
        robot.stop()
        time.sleep(0.1)
        assert rig["base"].v == 0.0
    assert not robot._connected


def test_estop_surfaces_from_act_and_the_robot_stops(tmp_path: Path, rig: dict[str, Any]) -> None:
    del rig["cfg"]["cameras"]
    robot = RealRobot.from_config(write(tmp_path, rig["cfg"]))
    with robot:
        rig["base"].set_estop(True)
        time.sleep(0.1)
        with pytest.raises(TracerError, match="emergency stop"):
            robot.act(Action(qpos=robot.observe().qpos, base_vel=np.array([0.3, 0.0])))
        assert robot.base is not None and robot.base.command == (0.0, 0.0)
        assert isinstance(robot.fault, TracerError)
        rig["base"].set_estop(False)
        assert wait_for(lambda: robot.base is not None and robot.base.fault is None)
        with pytest.raises(RobotFaultError, match="emergency stop.*clear_fault"):
            robot.act(Action(qpos=robot.observe().qpos, base_vel=np.array([0.3, 0.0])))  # latched until told
        robot.clear_fault()
        robot.act(Action(qpos=robot.observe().qpos, base_vel=np.array([0.1, 0.0])))
        assert robot.fault is None and robot.base.command == (0.1, 0.0)


def test_missing_port_fails_at_connect_naming_it(tmp_path: Path, rig: dict[str, Any]) -> None:
    cfg = rig["cfg"]
    del cfg["cameras"]
    cfg["arms"]["right"]["port"] = "/dev/ttyDXL_puppet_right_missing"
    robot = RealRobot.from_config(write(tmp_path, cfg))  # building touches no hardware
    with pytest.raises(DynamixelError, match="/dev/ttyDXL_puppet_right_missing"):
        robot.connect()
    assert not robot.arms["left"].bus.is_open  # what was already opened is released


def test_wrong_servo_id_fails_at_connect_naming_it(tmp_path: Path, rig: dict[str, Any]) -> None:
    cfg = rig["cfg"]
    del cfg["cameras"]
    servos = [EmulatedServo(i) for i in (1, 2, 3, 4, 5, 6, 7, 8)] + [EmulatedServo(10)]
    with DynamixelChainEmulator(servos) as wrong:
        cfg["arms"]["left"]["port"] = wrong.port
        robot = RealRobot.from_config(write(tmp_path, cfg))
        with pytest.raises(DynamixelError, match=r"servo ID 9 \(gripper\) did not answer on " + wrong.port):
            robot.connect()


def test_config_errors_name_the_entry(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        RealRobot.from_config(tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({"arms": {"left": {"port": "/dev/a"}}, "base": {"max_linear": 5.0}}))
    with pytest.raises(ConfigError, match="max_linear"):
        RealRobot.from_config(p)
    p.write_text(yaml.safe_dump({"arms": {"left": {"port": "/dev/a"}}}))
    with pytest.raises(ConfigError, match="right"):
        RealRobot.from_config(p)
    p.write_text(yaml.safe_dump({"arms": {"left": {"port": "/dev/a", "prot": 1}, "right": {"port": "/dev/b"}}}))
    with pytest.raises(ConfigError, match="prot"):
        RealRobot.from_config(p)


def test_teleop_cli_on_the_emulated_robot_and_cockpit(tmp_path: Path) -> None:
    """`robomatch teleop --config` end to end: follower and leader buses on ptys, pedal IMUs on ptys, keys on stdin."""
    import subprocess
    import sys

    from hardware.episodes import EpisodeReader, list_episodes
    from hardware.real.dynamixel import radians_to_ticks

    with (
        DynamixelChainEmulator.interbotix_arm("follower") as fl,
        DynamixelChainEmulator.interbotix_arm("follower") as fr,
        DynamixelChainEmulator.interbotix_arm("leader") as ll,
        DynamixelChainEmulator.interbotix_arm("leader") as lr,
        Wt901Emulator(rate_hz=100) as pl,
        Wt901Emulator(rate_hz=100) as pr,
    ):
        for leader in (ll, lr):
            leader.servos[9].set_position(radians_to_ticks(-0.6842))  # both leader grippers closed: start
            leader.servos[1].set_position(radians_to_ticks(0.3))
        cfg = {
            "arms": {"left": {"port": fl.port, "latency_ms": 150}, "right": {"port": fr.port, "latency_ms": 150}},
            "cockpit": {
                "leaders": {
                    "left": {"port": ll.port, "latency_ms": 150},
                    "right": {"port": lr.port, "latency_ms": 150},
                },
                "pedals": {"left": {"port": pl.port}, "right": {"port": pr.port}},
            },
        }
        out = tmp_path / "eps"
        proc = subprocess.Popen(
            [sys.executable, "-m", "robomatch_bt", "teleop", "--config", str(write(tmp_path, cfg)), "--task", "wipe_table",
             "--subtasks", "reach,wipe", "--out", str(out), "--json"],
            cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert proc.stdin is not None
        try:
            deadline = time.monotonic() + 30
            while not list(out.glob(".episode_*.tmp")) and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)  # recording has begun once the temporary episode file exists
            assert proc.poll() is None, (proc.communicate()[1], fl.faults, fr.faults, ll.faults, lr.faults)
            time.sleep(0.5)
            proc.stdin.write("m\n")
            proc.stdin.flush()
            time.sleep(0.4)
            proc.stdin.write("q\n")
            proc.stdin.flush()
            stdout, stderr = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert proc.returncode == 0, stderr
        # the JSON line; a loaded machine may add the CLI's "fell below 42 Hz" note after it
        [row] = json.loads(next(line for line in stdout.splitlines() if line.startswith("[")))
        assert row["stopped_by"] == "operator" and [m[0] for m in row["marks"]] == ["reach"]
        [path] = list_episodes(out)
        with EpisodeReader(path) as r:
            assert r.meta["mean_rate_hz"] > 30.0 and len(r) > 20
            assert r.action[-1, 0] == pytest.approx(0.3, abs=0.01)  # the followers' target copies the leader waist
        assert not any(s.torque for s in ll.servos.values())  # leaders stayed limp
        assert fl.servos[1].present_position() == pytest.approx(radians_to_ticks(0.3), abs=3)  # follower followed
