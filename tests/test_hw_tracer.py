"""The Tracer driver against the emulated base on python-can's virtual bus."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Iterator

import pytest
from hw_fixtures import ControlLoop

from hardware.real import tracer_frames as tf
from hardware.real.emulators.tracer import TracerEmulator
from hardware.real.tracer import TracerBase, TracerError, TracerEStopError

_channels = itertools.count()


def wait_for(cond: Callable[[], bool], timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return cond()


def accepts(base: TracerBase, v: float) -> bool:
    try:
        base.set_velocity(v, 0.0)
    except TracerError:
        return False
    return True


@pytest.fixture
def pair() -> Iterator[tuple[TracerEmulator, TracerBase]]:
    channel = f"tracer-test-{next(_channels)}"
    with TracerEmulator(channel=channel) as emu:
        base = TracerBase(channel=channel, interface="virtual", max_linear=0.5, max_angular=1.0)
        base.connect()
        try:
            yield emu, base
        finally:
            base.disconnect()


def test_frames_round_trip() -> None:
    assert tf.encode_motion(0.25, -0.5) == bytes([0x00, 0xFA, 0xFE, 0x0C, 0, 0, 0, 0])
    assert tf.decode_motion(tf.encode_motion(-1.2, 0.75)) == (-1.2, 0.75)
    s = tf.SystemState(1, 1, 25.3, 0x0102, 7)
    assert tf.SystemState.decode(s.encode()) == s
    assert tf.decode_odometry(tf.encode_odometry(-1234, 5678)) == (-1234, 5678)


def test_connect_sets_can_mode_and_a_commanding_loop_drives_the_base(pair: tuple[TracerEmulator, TracerBase]) -> None:
    emu, base = pair
    assert emu.mode == tf.MODE_CAN
    t0 = time.monotonic()
    n0 = emu.commands_received
    time.sleep(0.5)
    rate = (emu.commands_received - n0) / 0.5
    assert 30 <= rate <= 60  # an idle driver streams zero at 50 Hz, with slack for a loaded machine
    assert all(c.v == 0.0 and c.omega == 0.0 for c in emu.commands_since(t0))  # zero only: nobody commanded
    assert base.set_velocity(2.0, -3.0) == (0.5, -1.0)  # clamped to the operating limits
    cmd = [2.0, -3.0]
    loop = ControlLoop(lambda: base.set_velocity(cmd[0], cmd[1])).start()  # the base moves while commanded
    try:
        assert wait_for(lambda: abs(base.state().v - 0.5) < 1e-3 and abs(base.state().omega + 1.0) < 1e-3)
        cmd[:] = [0.3, 0.0]
        assert wait_for(lambda: abs(base.state().omega) < 1e-3)
        x0 = base.state().pose[0]
        time.sleep(0.4)
        st = base.state()
    finally:
        loop.silence()
    assert not loop.errors
    assert st.pose[0] - x0 == pytest.approx(0.3 * 0.4, abs=0.05)  # odometry from 0x311
    assert abs(st.pose[1]) < 0.05 and st.battery_v == pytest.approx(26.4)


def test_stop_zeroes_at_once(pair: tuple[TracerEmulator, TracerBase]) -> None:
    emu, base = pair
    base.command_timeout_s = 10.0  # keep the silence watchdog out of it: any zero frame must come from stop()
    loop = ControlLoop(lambda: base.set_velocity(0.4, 0.2)).start()
    assert wait_for(lambda: emu.v == pytest.approx(0.4))
    loop.silence()
    n_moving = loop.calls
    base.stop()
    assert base.command == (0.0, 0.0)
    assert wait_for(lambda: emu.v == 0.0 and emu.omega == 0.0, timeout=0.3)  # well before its own 0.5 s stop
    log = list(emu.command_log)
    moving = [k for k, c in enumerate(log) if (c.v, c.omega) != (0.0, 0.0)]
    assert len(moving) == n_moving and (log[moving[-1] + 1].v, log[moving[-1] + 1].omega) == (0.0, 0.0)


def test_estop_surfaces_as_an_error_and_zeroes_the_command(pair: tuple[TracerEmulator, TracerBase]) -> None:
    emu, base = pair
    base.set_velocity(0.4, 0.0)
    emu.set_estop(True)
    assert wait_for(lambda: base.state().estop)
    with pytest.raises(TracerEStopError, match="emergency stop"):
        base.set_velocity(0.1, 0.0)
    assert base.command == (0.0, 0.0)
    emu.set_estop(False)
    assert wait_for(lambda: not base.state().estop)
    assert wait_for(lambda: accepts(base, 0.1))  # released: commands are taken again
    assert base.command == (0.1, 0.0)


def test_base_that_goes_silent_zeroes_and_errors(pair: tuple[TracerEmulator, TracerBase]) -> None:
    emu, base = pair
    base.set_velocity(0.2, 0.0)
    emu.silent = True
    assert wait_for(lambda: not accepts(base, 0.2), timeout=2.0)
    with pytest.raises(TracerError, match="no state"):
        base.set_velocity(0.2, 0.0)
    assert base.command == (0.0, 0.0)


def test_emulated_base_honours_its_500_ms_command_timeout() -> None:
    channel = f"tracer-test-{next(_channels)}"
    with TracerEmulator(channel=channel) as emu:
        base = TracerBase(channel=channel, interface="virtual")
        base.connect()
        base._stop_evt.set()  # the driver's watchdog dies without a stop (a crashed process) ...
        assert base._thread is not None
        base._thread.join()
        base.set_velocity(0.3, 0.0)  # ... right after one last command
        assert wait_for(lambda: emu.v == pytest.approx(0.3))
        assert wait_for(lambda: emu.v == 0.0 and emu.timed_out, timeout=1.5)
        last = emu.command_log[-1]
        assert last.v == pytest.approx(0.3) and emu.timed_out_at is not None
        assert 0.5 <= emu.timed_out_at - last.t <= 0.5 + 0.1  # the base stopped itself, on its own 500 ms timer
        base.disconnect()


def test_no_base_on_the_channel_fails_at_connect_naming_it() -> None:
    base = TracerBase(channel="tracer-nobody-home", interface="virtual", connect_timeout_s=0.2)
    with pytest.raises(TracerError, match="tracer-nobody-home"):
        base.connect()
