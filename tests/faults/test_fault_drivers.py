"""The drivers' reliability defects, each reproduced against the emulators and shown fixed.

Real parts throughout: Protocol 2.0 bytes on a pty (the Dynamixel chain emulator), frames on
python-can's virtual bus (the Tracer emulator), wall-clock timing. Time bounds are asserted
with the emulators' own receive timestamps, and every wait polls with a generous bound.
"""

from __future__ import annotations

import itertools
import json
import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hw_fixtures import ControlLoop, wait_for

from hardware.interface import Action
from hardware.real import protocol2 as p2
from hardware.real import tracer_frames as tf
from hardware.real.config import ArmConfig, BaseConfig, RealRobotConfig
from hardware.real.dynamixel import (
    ADDR_GOAL_POSITION,
    DynamixelBus,
    DynamixelError,
    DynamixelPortError,
    DynamixelTimeoutError,
)
from hardware.real.emulators.dynamixel import DynamixelChainEmulator
from hardware.real.emulators.tracer import TracerEmulator
from hardware.real.robot import RealRobot, RobotFaultError
from hardware.real.tracer import TracerBase, TracerStandbyError
from robomatch_bt.cli import main as cli_main

LATENCY_MS = 60.0
"""Generous reply margin: the emulators share two loaded CPU cores with the tests."""
ROBOT_LATENCY_MS = 150.0
"""Wider still for the whole robot, whose two chains, base and control loop all share those cores."""
SILENCE_TO_ZERO_S = 0.150
_channels = itertools.count()


def _channel() -> str:
    return f"faults-{next(_channels)}"


@pytest.fixture
def tracer() -> Iterator[tuple[TracerEmulator, TracerBase]]:
    channel = _channel()
    with TracerEmulator(channel=channel) as emu:
        base = TracerBase(channel=channel, interface="virtual", max_linear=0.5, max_angular=1.0)
        base.connect()
        try:
            yield emu, base
        finally:
            base.disconnect()


def _follower() -> DynamixelChainEmulator:
    return DynamixelChainEmulator.interbotix_arm("follower")


@pytest.fixture
def robot_rig(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """Two follower arms (the left one behind a stable link path, so it can be unplugged) and a base."""
    channel = _channel()
    with (
        DynamixelChainEmulator.interbotix_arm("follower", link=str(tmp_path / "ttyDXL_left")) as left,
        _follower() as right,
        TracerEmulator(channel=channel) as base,
    ):
        cfg = RealRobotConfig(
            arms={
                "left": ArmConfig(port=left.port, latency_ms=ROBOT_LATENCY_MS),
                "right": ArmConfig(port=right.port, latency_ms=ROBOT_LATENCY_MS),
            },
            base=BaseConfig(channel=channel, interface="virtual"),
        )
        robot = RealRobot(cfg)
        robot.connect()
        try:
            yield {"robot": robot, "left": left, "right": right, "base": base}
        finally:
            robot.stop()
            robot.disconnect()


def _moving_loop(robot: RealRobot, v: float = 0.3) -> ControlLoop:
    q = robot.observe().qpos

    def step() -> None:
        robot.observe()
        robot.act(Action(qpos=q, base_vel=np.array([v, 0.0])))

    return ControlLoop(step).start()


# 1. the Tracer driver re-sent the last command on its own -------------------------------------


def test_tracer_sends_only_what_the_loop_commands_and_zeroes_a_silent_loop_within_150_ms(
    tracer: tuple[TracerEmulator, TracerBase],
) -> None:
    emu, base = tracer
    t_start = time.monotonic()
    loop = ControlLoop(lambda: base.set_velocity(0.3, 0.0)).start()
    assert wait_for(lambda: emu.v == pytest.approx(0.3))
    time.sleep(0.2)
    t_last_call = loop.silence()  # the control loop hangs: no stop(), no more commands
    assert not loop.errors
    assert wait_for(lambda: emu.v == 0.0, timeout=1.0)
    time.sleep(0.6)  # past the base's own 500 ms timeout: the driver must not have kept it alive
    log = emu.commands_since(t_start)
    moving = [c for c in log if (c.v, c.omega) != (0.0, 0.0)]
    assert len(moving) == loop.calls  # one frame per set_velocity: nothing re-sent by the driver
    last_moving = moving[-1]
    after = [c for c in log if c.t > last_moving.t]
    assert after and all((c.v, c.omega) == (0.0, 0.0) for c in after)
    gap = after[0].t - last_moving.t  # both timestamps are the emulated base's own receive times
    assert gap <= SILENCE_TO_ZERO_S, f"the base was commanded zero {gap * 1e3:.0f} ms after the loop fell silent"
    assert after[0].t - t_last_call <= SILENCE_TO_ZERO_S
    assert emu.v == 0.0 and not emu.timed_out  # stopped by the driver's zero, not by the base's own timeout
    assert base.command == (0.0, 0.0) and base.silence_stops >= 1  # more if the loop itself stalled under load


def test_a_loop_that_resumes_drives_again_only_with_fresh_commands(tracer: tuple[TracerEmulator, TracerBase]) -> None:
    emu, base = tracer
    base.set_velocity(0.2, 0.0)
    assert wait_for(lambda: base.command == (0.0, 0.0), timeout=1.0)  # one command holds ~100 ms, no longer
    time.sleep(0.1)
    assert emu.v == 0.0
    loop = ControlLoop(lambda: base.set_velocity(0.25, 0.0)).start()
    try:
        assert wait_for(lambda: emu.v == pytest.approx(0.25))
    finally:
        loop.silence()
    assert wait_for(lambda: emu.v == 0.0, timeout=1.0)


# 2. standby (control mode 0) went unnoticed ----------------------------------------------------


def test_a_power_cycled_base_is_reported_in_standby_and_not_assumed_in_command_mode(
    tracer: tuple[TracerEmulator, TracerBase], caplog: pytest.LogCaptureFixture
) -> None:
    emu, base = tracer
    loop = ControlLoop(lambda: base.set_velocity(0.3, 0.0)).start()
    assert wait_for(lambda: emu.v == pytest.approx(0.3))
    pose_before = base.state().pose.copy()
    with caplog.at_level(logging.WARNING, logger="hardware.real.tracer"):
        emu.power_cycle()
        assert wait_for(lambda: not loop.running, timeout=1.0)
        assert wait_for(  # logged by the driver's thread, just after it raised the flag the loop tripped on
            lambda: any(
                "dropped out of CAN command mode" in r.message and r.levelno == logging.WARNING for r in caplog.records
            )
        )
    loop.silence()
    assert [type(e) for e in loop.errors] == [TracerStandbyError]
    assert isinstance(base.fault, TracerStandbyError) and base.state().standby
    with pytest.raises(TracerStandbyError, match="power-cycled or the RC transmitter took over"):
        base.set_velocity(0.3, 0.0)
    assert base.command == (0.0, 0.0)
    time.sleep(0.3)
    assert emu.mode == tf.MODE_STANDBY and emu.v == 0.0  # the driver did not take command mode back by itself
    assert np.abs(base.state().pose - pose_before).max() < 0.05  # wheel counters restarted: no odometry jump
    base.enable_command_mode()  # the caller's explicit decision
    assert emu.mode == tf.MODE_CAN and base.fault is None and base.command == (0.0, 0.0)
    loop = ControlLoop(lambda: base.set_velocity(0.2, 0.0)).start()
    try:
        assert wait_for(lambda: emu.v == pytest.approx(0.2))
    finally:
        loop.silence()


def test_rc_takeover_is_standby_and_command_mode_comes_back_only_when_the_rc_lets_go(
    tracer: tuple[TracerEmulator, TracerBase],
) -> None:
    emu, base = tracer
    emu.set_rc_control(True)
    assert wait_for(lambda: isinstance(base.fault, TracerStandbyError))
    with pytest.raises(TracerStandbyError, match="did not return to CAN command mode"):
        base.enable_command_mode(timeout_s=0.3)
    assert isinstance(base.fault, TracerStandbyError)
    emu.set_rc_control(False)
    time.sleep(0.1)
    assert emu.mode == tf.MODE_STANDBY and isinstance(base.fault, TracerStandbyError)  # still latched
    base.enable_command_mode()
    assert base.fault is None and base.set_velocity(0.1, 0.0) == (0.1, 0.0)


def test_connect_to_a_base_held_by_the_rc_says_so() -> None:
    channel = _channel()
    with TracerEmulator(channel=channel) as emu:
        emu.set_rc_control(True)
        base = TracerBase(channel=channel, interface="virtual", connect_timeout_s=0.3)
        with pytest.raises(TracerStandbyError, match="control mode 0"):
            base.connect()


# 3. a failing part did not stop the robot ------------------------------------------------------


def test_a_servo_lost_mid_run_stops_the_whole_robot_until_cleared(robot_rig: dict[str, Any]) -> None:
    robot: RealRobot = robot_rig["robot"]
    emu_base: TracerEmulator = robot_rig["base"]
    loop = _moving_loop(robot)
    assert wait_for(lambda: emu_base.v == pytest.approx(0.3))
    robot_rig["left"].servos[4].answering = False  # the elbow's cable comes loose
    assert wait_for(lambda: not loop.running, timeout=2.0)
    loop.silence()
    assert [type(e) for e in loop.errors] == [DynamixelTimeoutError]
    t_fault = time.monotonic()
    assert isinstance(robot.fault, DynamixelTimeoutError) and "servo ID 4" in (robot.fault_reason or "")
    assert robot.base is not None and robot.base.command == (0.0, 0.0)
    assert wait_for(lambda: emu_base.v == 0.0, timeout=0.3)  # well before the base's own 500 ms timeout
    right = robot_rig["right"].servos[1]  # the healthy arm holds where it is
    assert int.from_bytes(right.table[ADDR_GOAL_POSITION : ADDR_GOAL_POSITION + 4], "little", signed=True) == (
        right.present_position()
    )
    q = np.zeros(14)
    with pytest.raises(RobotFaultError, match=r"servo ID 4.*clear_fault\(\)"):
        robot.act(Action(qpos=q, base_vel=np.array([0.3, 0.0])))
    with pytest.raises(RobotFaultError):
        robot.act(Action(qpos=q, base_vel=np.array([0.3, 0.0])))
    time.sleep(0.1)
    assert all((c.v, c.omega) == (0.0, 0.0) for c in emu_base.commands_since(t_fault))
    with pytest.raises(DynamixelTimeoutError):
        robot.clear_fault()  # the servo is still gone: the robot stays stopped
    assert robot.fault is not None
    robot_rig["left"].servos[4].answering = True
    robot.clear_fault()
    assert robot.fault is None
    loop = _moving_loop(robot, 0.2)
    try:
        assert wait_for(lambda: emu_base.v == pytest.approx(0.2))
    finally:
        loop.silence()
    assert not loop.errors


def test_a_base_dropping_to_standby_in_act_stops_the_arms_too(robot_rig: dict[str, Any]) -> None:
    robot: RealRobot = robot_rig["robot"]
    loop = _moving_loop(robot)
    assert wait_for(lambda: robot_rig["base"].v == pytest.approx(0.3))
    robot_rig["base"].power_cycle()
    assert wait_for(lambda: not loop.running, timeout=2.0)
    loop.silence()
    assert [type(e) for e in loop.errors] == [TracerStandbyError]
    assert isinstance(robot.fault, TracerStandbyError)
    with pytest.raises(RobotFaultError, match="standby|CAN command mode"):
        robot.act(Action(qpos=robot.observe().qpos))  # observe still works; moving does not
    robot.clear_fault()  # acknowledging asks the base for command mode again
    assert robot_rig["base"].mode == tf.MODE_CAN and robot.fault is None
    robot.act(Action(qpos=robot.observe().qpos, base_vel=np.array([0.1, 0.0])))


# 4. a lost serial port left the SDK's busy flag set --------------------------------------------


def test_an_unplugged_adapter_raises_naming_the_port_and_reopen_works(tmp_path: Path) -> None:
    link = str(tmp_path / "ttyDXL_test")
    with DynamixelChainEmulator.interbotix_arm("follower", link=link) as emu:
        bus = DynamixelBus(emu.port, retries=1, latency_ms=ROBOT_LATENCY_MS).open()  # no timeouts expected here
        try:
            assert bus.read_state([1, 2]).position.shape == (2,)
            emu.unplug()
            with pytest.raises(DynamixelPortError, match=f"lost the Dynamixel port {link}.*reopen"):
                bus.read_state([1, 2])
            for call in (lambda: bus.read_state([1, 2]), lambda: bus.ping(1), lambda: bus.write_positions({1: 0.0})):
                with pytest.raises(DynamixelPortError, match=f"{link} was lost") as info:
                    call()
                assert "in use" not in str(info.value)
            with pytest.raises(DynamixelError, match=f"cannot open the Dynamixel port '{link}'"):
                bus.reopen()  # still unplugged
            emu.replug()
            bus.reopen()
            assert bus.ping(1) == 1120 and bus.read_state([1, 2, 4]).position.shape == (3,)
        finally:
            bus.close()


def test_the_robot_reconnects_an_unplugged_arm_on_clear_fault(robot_rig: dict[str, Any]) -> None:
    robot: RealRobot = robot_rig["robot"]
    left: DynamixelChainEmulator = robot_rig["left"]
    loop = _moving_loop(robot)
    assert wait_for(lambda: robot_rig["base"].v == pytest.approx(0.3))
    held = {i: s.present_position() for i, s in left.servos.items()}
    left.unplug()
    assert wait_for(lambda: not loop.running, timeout=2.0)
    loop.silence()
    assert [type(e) for e in loop.errors] == [DynamixelPortError]
    assert left.port in str(loop.errors[0])
    assert wait_for(lambda: robot_rig["base"].v == 0.0, timeout=0.3)
    left.replug()
    robot.clear_fault()
    assert robot.fault is None and robot.arms["left"].connected
    assert all(s.torque for s in left.servos.values())
    assert {i: s.present_position() for i, s in left.servos.items()} == pytest.approx(held, abs=2)  # no jump
    robot.act(Action(qpos=robot.observe().qpos))


# 5. one lost or wrong-ID status packet aborted the cycle ---------------------------------------


@pytest.fixture
def chain() -> Iterator[DynamixelChainEmulator]:
    with _follower() as emu:
        yield emu


def _sync_reads(emu: DynamixelChainEmulator) -> int:
    return sum(1 for p in emu.received if p.instruction == p2.INST_SYNC_READ)


def test_a_lost_status_packet_is_retried_once(chain: DynamixelChainEmulator) -> None:
    with DynamixelBus(chain.port, latency_ms=LATENCY_MS, cycle_budget_s=1.0) as bus:
        bus.read_state([1, 2, 4])
        chain.drop_next = 1
        assert bus.read_state([1, 2, 4]).position.shape == (3,)
        assert bus.read_retries == 1
        chain.drop_next = 4  # ID 1's reply lost again on the retry (the first attempt loses all three)
        with pytest.raises(DynamixelTimeoutError, match=r"servo ID 1 .*did not answer \(sync read, 2 attempts"):
            bus.read_state([1, 2, 4])
        chain.drop_next = 0
        assert bus.read_state([1, 2, 4]).position.shape == (3,)


def test_a_wrong_id_status_packet_is_retried_and_named(chain: DynamixelChainEmulator) -> None:
    with DynamixelBus(chain.port, latency_ms=LATENCY_MS, cycle_budget_s=1.0) as bus:
        chain.wrong_id_next = 1
        assert bus.read_state([1, 2]).position.shape == (2,)
        assert bus.read_retries == 1
        chain.wrong_id_next = 4
        with pytest.raises(DynamixelTimeoutError, match="packets from ID 200 came instead"):
            bus.read_state([1, 2])


def test_no_retry_when_it_would_not_fit_in_the_20_ms_cycle(chain: DynamixelChainEmulator) -> None:
    # with a 60 ms latency margin a lost reply is noticed only after ~120 ms: already past the budget
    with DynamixelBus(chain.port, latency_ms=LATENCY_MS, cycle_budget_s=0.02) as bus:
        bus.read_state([1, 2])
        n = _sync_reads(chain)
        chain.drop_next = 1
        with pytest.raises(DynamixelTimeoutError, match="no retry: .* of the 20 ms cycle budget were used"):
            bus.read_state([1, 2])
        assert _sync_reads(chain) == n + 1  # one try, no retry
        assert bus.read_state([1, 2]).position.shape == (2,)  # the next cycle reads normally


def test_hardware_scan_lists_ids_and_models(chain: DynamixelChainEmulator, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["hardware", "scan", "--port", chain.port]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines()[1:]]
    assert [int(r[0]) for r in rows] == list(range(1, 10))
    assert rows[0][1:3] == ["1120", "XM540-W270"] and rows[8][1:3] == ["1020", "XM430-W350"]
    chain.servos[5].answering = False
    assert cli_main(["hardware", "scan", "--port", chain.port, "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in found] == [1, 2, 3, 4, 6, 7, 8, 9] and found[0]["model"] == 1120


def test_hardware_scan_fails_clearly(chain: DynamixelChainEmulator, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["hardware", "scan", "--port", "/dev/ttyDXL_not_here"]) == 2
    assert "cannot open the Dynamixel port '/dev/ttyDXL_not_here'" in capsys.readouterr().err
    assert cli_main(["hardware", "scan", "--port", chain.port, "--baud", "12345"]) == 2
    assert "12345" in capsys.readouterr().err
    for s in chain.servos.values():
        s.answering = False
    assert cli_main(["hardware", "scan", "--port", chain.port]) == 1
    assert f"no servo answered on {chain.port}" in capsys.readouterr().err
