"""IMU readers: WT901 packet parsing with garbage, on a real pty; BNO055 registers; quaternion form."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from hardware.real.emulators.imu import Bno055SerialEmulator, Wt901Emulator, wt901_frame
from hardware.real.imu import Bno055, Bno055Uart, Wt901Parser, Wt901Reader, canonical, wt901_packet
from hardware.teleop.mapping import pitch_from_quat


def test_parser_decodes_scaled_values() -> None:
    p = Wt901Parser()
    frame = wt901_frame(
        np.array([0.9, 0.1, -0.3, 0.2]),
        np.array([100.0, 0, -250.0]),
        np.array([0, 0, 1.0]),
        np.array([10.0, -20.0, 30.0]),
    )
    assert p.feed(frame, t=1.0) == 4
    s = p.sample
    assert s.accel[2] == pytest.approx(9.80665, rel=1e-3)
    assert s.gyro[0] == pytest.approx(math.radians(100.0), rel=1e-3)
    assert np.degrees(s.euler) == pytest.approx([10.0, -20.0, 30.0], abs=0.01)
    np.testing.assert_allclose(s.quat, canonical(np.array([0.9, 0.1, -0.3, 0.2])), atol=1e-4)
    assert s.t == 1.0 and s.quat[0] >= 0 and np.linalg.norm(s.quat) == pytest.approx(1.0)


def test_parser_resyncs_after_garbage_and_rejects_bad_checksums() -> None:
    p = Wt901Parser()
    good = wt901_packet(0x59, (16384, 0, 16384, 0))
    bad = bytearray(wt901_packet(0x59, (0, 32767, 0, 0)))
    bad[10] ^= 0xFF
    stream = b"\x55\x59\x00" + bytes(bad) + b"\x00\xff\x55" + good[:5]
    assert p.feed(stream) == 0
    assert p.feed(good[5:]) == 1  # split across reads
    assert p.bad_checksums >= 1 and p.skipped_bytes > 0
    np.testing.assert_allclose(p.sample.quat, [math.sqrt(0.5), 0, math.sqrt(0.5), 0], atol=1e-4)


def test_negative_w_is_flipped() -> None:
    p = Wt901Parser()
    p.feed(wt901_packet(0x59, (-16384, 0, -16384, 0)))
    assert p.sample.quat[0] > 0
    np.testing.assert_allclose(p.sample.quat, [math.sqrt(0.5), 0, math.sqrt(0.5), 0], atol=1e-4)


def test_reader_on_a_pty_with_garbage_tracks_the_pedal() -> None:
    with Wt901Emulator(rate_hz=200, garbage_every=3, seed=1) as emu:
        reader = Wt901Reader(emu.port, name="left_pedal")
        reader.connect()
        try:
            reader.wait_for_data(2.0)
            emu.set_pitch(math.radians(12.0))
            deadline = time.monotonic() + 2.0
            while (
                abs(pitch_from_quat(reader.latest().quat) - math.radians(12.0)) > 1e-3 and time.monotonic() < deadline
            ):
                time.sleep(0.01)
            s = reader.latest()
            assert pitch_from_quat(s.quat) == pytest.approx(math.radians(12.0), abs=1e-3)
            assert time.monotonic() - s.t < 0.2
            time.sleep(0.1)
            assert reader.parser.bad_checksums > 0  # the garbage arrived and was thrown away
            # no corrupted packet ever reached the sample: its content was (0, 1, 0, 0)
            assert reader.latest().quat[0] > 0.9
            emu.paused = True
            time.sleep(0.3)
            assert time.monotonic() - reader.latest().t > 0.2  # stale data shows as old (pedals then zero)
        finally:
            reader.disconnect()


def test_reader_on_a_missing_port_names_it() -> None:
    with pytest.raises(OSError, match="/dev/ttyIMU_missing"):
        Wt901Reader("/dev/ttyIMU_missing").connect()


def test_bno055_sets_ndof_and_reads_unit_w_first_quaternions() -> None:
    chip = Bno055SerialEmulator()
    imu = Bno055(Bno055Uart(chip))
    imu.connect()
    assert chip.mode == 0x0C
    q = np.array([0.5, 0.5, -0.5, 0.5])
    chip.set_quaternion(q, sign=-1.0)  # the chip reports -q: same rotation
    chip.overrun_next = 1  # one over-run reply, retried
    got = imu.quaternion()
    np.testing.assert_allclose(got, q, atol=1e-3)
    assert got[0] >= 0 and np.linalg.norm(got) == pytest.approx(1.0)


def test_bno055_wrong_chip_is_refused() -> None:
    chip = Bno055SerialEmulator()
    chip.registers[0] = 0x12
    with pytest.raises(OSError, match="not a BNO055"):
        Bno055(Bno055Uart(chip)).connect()


def test_bno055_over_a_pty_through_the_robot_imu_adapter() -> None:
    from hardware.real.emulators.imu import Bno055PtyEmulator
    from hardware.real.robot import Bno055Serial

    with Bno055PtyEmulator() as emu:
        emu.chip.set_quaternion(np.array([0.0, 0.0, 0.0, 1.0]), sign=-1.0)
        imu = Bno055Serial(emu.port, name="right_ee")
        imu.connect()
        try:
            assert emu.chip.mode == 0x0C
            np.testing.assert_allclose(imu.latest().quat, [0.0, 0.0, 0.0, 1.0], atol=1e-3)
        finally:
            imu.disconnect()
