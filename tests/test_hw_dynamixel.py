"""The Dynamixel driver against the pty servo emulator: real Protocol 2.0 bytes on a pseudo-terminal."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator

import numpy as np
import pytest

from hardware.real import protocol2 as p2
from hardware.real.arms import MAX_STEP_RAD, ViperX300Follower, WidowX250Leader
from hardware.real.dynamixel import (
    DynamixelBus,
    DynamixelError,
    DynamixelHardwareError,
    DynamixelTimeoutError,
    radians_to_ticks,
    ticks_to_radians,
)
from hardware.real.emulators.dynamixel import DynamixelChainEmulator, EmulatedServo

LATENCY_MS = 60.0
"""Generous reply margin: the emulator shares two loaded CPU cores with the test."""


@pytest.fixture
def arm_emulator() -> Iterator[DynamixelChainEmulator]:
    with DynamixelChainEmulator.interbotix_arm("follower") as emu:
        yield emu


@pytest.fixture
def bus(arm_emulator: DynamixelChainEmulator) -> Iterator[DynamixelBus]:
    # a generous cycle budget too: these tests are about the protocol, not about fitting retries into 20 ms
    with DynamixelBus(arm_emulator.port, retries=1, latency_ms=LATENCY_MS, cycle_budget_s=1.0) as b:
        yield b


def test_crc_matches_the_protocol_reference_packet() -> None:
    # the read example of the Protocol 2.0 e-manual: ID 1, read 4 bytes from address 132
    pkt = p2.build_packet(1, p2.INST_READ, bytes([0x84, 0x00, 0x04, 0x00]))
    assert pkt.hex(" ") == "ff ff fd 00 01 07 00 02 84 00 04 00 1d 15"
    stuffed = p2.stuff(b"\x03\xff\xff\xfd\x01")
    assert stuffed == b"\x03\xff\xff\xfd\xfd\x01" and p2.unstuff(stuffed) == b"\x03\xff\xff\xfd\x01"
    parsed = p2.PacketParser().feed(b"\x00\x13" + pkt)  # garbage before a packet
    assert parsed == [p2.Packet(1, p2.INST_READ, bytes([0x84, 0, 4, 0]), True)]


def test_ticks_and_radians() -> None:
    assert ticks_to_radians(2048) == 0.0
    assert ticks_to_radians(3072) == pytest.approx(math.pi / 2)
    assert ticks_to_radians(3072, reverse=True) == pytest.approx(-math.pi / 2)
    for r in (-2.0, -0.1, 0.0, 1.3):
        assert ticks_to_radians(radians_to_ticks(r)) == pytest.approx(r, abs=2 * math.pi / 4096)
        assert radians_to_ticks(r, reverse=True) == radians_to_ticks(-r)


def test_sync_write_then_sync_read_gives_the_values_back(
    bus: DynamixelBus, arm_emulator: DynamixelChainEmulator
) -> None:
    ids = [1, 2, 4, 6, 7, 8, 9]
    assert bus.ping(1) == 1120 and bus.ping(9) == 1020  # XM540-W270, XM430-W350
    bus.set_torque(ids, True)
    targets = {1: 0.5, 2: -0.3, 4: 0.8, 6: -1.2, 7: 0.1, 8: 2.0, 9: -0.4}
    bus.write_positions(targets)
    state = bus.read_state(ids)
    np.testing.assert_allclose(state.position, list(targets.values()), atol=2 * math.pi / 4096)
    assert state.current[0] > 0  # torque on draws current
    # what actually went over the wire was one sync write of goal positions
    sync_writes = [p for p in arm_emulator.received if p.instruction == p2.INST_SYNC_WRITE]
    assert sync_writes and sync_writes[-1].params[:2] == bytes([116, 0])


def test_operating_mode_and_eeprom_lock(bus: DynamixelBus, arm_emulator: DynamixelChainEmulator) -> None:
    bus.set_torque([9], True)
    bus.set_operating_mode(9, 5)  # needs torque off: the driver turns it off and back on
    assert arm_emulator.servos[9].table[11] == 5 and bus.torque_enabled(9)
    with pytest.raises(DynamixelError, match="refused"):
        bus.write(9, 11, 1, 3)  # a raw EEPROM write with torque on is refused by the servo
    with pytest.raises(ValueError, match="operating mode 7"):
        bus.set_operating_mode(9, 7)


def test_shadow_follows_its_master_mirrored(bus: DynamixelBus, arm_emulator: DynamixelChainEmulator) -> None:
    bus.set_shadow(3, 2)
    bus.set_drive_mode_reverse(3, True)
    bus.set_torque([2, 3], True)
    bus.write_positions({2: 0.6})  # only the master is commanded
    state = bus.read_state([2, 3])
    np.testing.assert_allclose(state.position, [0.6, 0.6], atol=0.002)
    master, shadow = arm_emulator.servos[2], arm_emulator.servos[3]
    assert master.motor_ticks - 2048 == pytest.approx(-(shadow.motor_ticks - 2048), abs=1)  # physically mirrored


def test_a_servo_that_stops_answering_is_named(bus: DynamixelBus, arm_emulator: DynamixelChainEmulator) -> None:
    arm_emulator.servos[4].answering = False
    with pytest.raises(DynamixelTimeoutError, match="servo ID 4 .* did not answer"):
        bus.read_state([1, 2, 4, 6])
    with pytest.raises(DynamixelTimeoutError, match="servo ID 4"):
        bus.ping(4)
    arm_emulator.servos[4].answering = True
    assert bus.read_state([1, 2, 4, 6]).position.shape == (4,)


def test_corrupt_crc_is_retried_then_reported(bus: DynamixelBus, arm_emulator: DynamixelChainEmulator) -> None:
    arm_emulator.corrupt_next = 1
    assert bus.read_state([1, 2]).position.shape == (2,)  # one bad reply: the retry succeeds
    arm_emulator.corrupt_next = 100
    with pytest.raises(DynamixelError, match="corrupt reply"):
        bus.read_state([1, 2])
    with pytest.raises(DynamixelError, match="corrupt"):
        bus.ping(1)
    arm_emulator.corrupt_next = 0
    # an instruction with a wrong CRC reaching a servo over the wire is counted and answered with a CRC error
    fd = os.open(arm_emulator.port, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, p2.build_packet(1, p2.INST_PING)[:-1] + b"\x00")
    finally:
        os.close(fd)
    deadline = time.monotonic() + 2.0
    while arm_emulator.bad_crc_received == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert arm_emulator.bad_crc_received == 1
    reply = p2.PacketParser().feed(arm_emulator.handle(p2.Packet(1, p2.INST_PING, b"", crc_ok=False)))
    assert reply[0].instruction == p2.INST_STATUS and reply[0].params[0] == p2.ERR_CRC
    assert bus.ping(1) == 1120  # the bus carries on


def test_hardware_error_surfaces_and_reboot_recovers(bus: DynamixelBus, arm_emulator: DynamixelChainEmulator) -> None:
    bus.set_torque([7], True)
    arm_emulator.servos[7].inject_hardware_error(0x20)
    with pytest.raises(DynamixelHardwareError, match="ID 7 .*overload") as info:
        bus.read_state([6, 7])
    assert info.value.bits == 0x20
    bus.recover(7, mode=3, torque=True)
    assert bus.hardware_error(7) == 0 and bus.torque_enabled(7)
    assert bus.read_state([6, 7]).position.shape == (2,)


def test_missing_port_fails_with_its_name() -> None:
    with pytest.raises(DynamixelError, match="/dev/ttyDXL_nowhere"):
        DynamixelBus("/dev/ttyDXL_nowhere").open()


def test_follower_arm_limits_each_step_and_converts_the_gripper(arm_emulator: DynamixelChainEmulator) -> None:
    arm = ViperX300Follower(DynamixelBus(arm_emulator.port, latency_ms=LATENCY_MS), name="left")
    arm.connect()
    try:
        assert arm_emulator.servos[3].secondary_id == 2 and arm_emulator.servos[5].reversed
        assert arm_emulator.servos[9].table[11] == 5 and arm_emulator.servos[1].table[11] == 3
        start = arm.read().qpos
        sent = arm.command(np.array([1.0, 0, 0, 0, 0, 0, 1.0]))
        assert sent[0] == pytest.approx(start[0] + MAX_STEP_RAD)  # clamped to 5 degrees
        for _ in range(20):
            arm.command(np.array([1.0, 0, 0, 0, 0, 0, 1.0]))
        q = arm.read().qpos
        assert q[0] == pytest.approx(1.0, abs=0.002)
        assert q[6] == pytest.approx(1.0, abs=0.002)  # gripper normalised: open
        assert ticks_to_radians(arm_emulator.servos[9].present_position()) == pytest.approx(1.4910, abs=0.002)
        # a hardware error mid-run: the arm reboots the servo and carries on
        arm_emulator.servos[8].inject_hardware_error(0x04)
        assert arm.read().qpos.shape == (7,)
        assert arm.bus.reboots == 1 and arm_emulator.servos[8].torque
    finally:
        arm.disconnect()


def test_leader_arm_keeps_torque_off_and_reads_the_operator() -> None:
    with DynamixelChainEmulator.interbotix_arm("leader") as emu:
        leader = WidowX250Leader(DynamixelBus(emu.port, latency_ms=LATENCY_MS), name="left")
        leader.connect()
        try:
            assert not any(s.torque for s in emu.servos.values())
            emu.servos[9].set_position(radians_to_ticks(-0.6842))  # operator closes the gripper
            emu.servos[1].set_position(radians_to_ticks(0.25))
            q = leader.read().qpos
            assert q[0] == pytest.approx(0.25, abs=0.002)
            assert leader.gripper_normalised() == pytest.approx(0.0, abs=0.01)
        finally:
            leader.disconnect()


def test_wrong_servo_id_fails_at_connect_with_its_name() -> None:
    servos = [EmulatedServo(i) for i in (1, 2, 3, 4, 5, 6, 7, 8, 19)]  # gripper set to ID 19 by mistake
    with DynamixelChainEmulator(servos) as emu:
        arm = ViperX300Follower(DynamixelBus(emu.port, retries=0, latency_ms=LATENCY_MS), name="right")
        with pytest.raises(DynamixelError, match=r"servo ID 9 \(gripper\) did not answer"):
            arm.connect()
        arm.disconnect()
