"""A Dynamixel Protocol 2.0 bus on dynamixel-sdk: sync read/write, modes, torque, shadows, reboot.

One ``DynamixelBus`` per U2D2 adapter (one per arm on RoboMatch). Every failure names the port,
the servo ID and what to check, because the usual causes (a loose cable, a wrong ID in a
config, a servo in hardware-error shutdown, an unplugged adapter) are fixed by a person at the robot.

A lost or garbled status packet in the cycle's sync read is retried (once for a lost or wrong-ID
reply, up to ``retries`` times for a corrupt one) when the retry is expected to fit in the cycle
budget (``cycle_budget_s``, 20 ms by default); otherwise the read fails at once rather than
stretching the control cycle. Single-servo transactions retry one lost reply too. A serial port that disappears (the U2D2 unplugged) raises
:class:`DynamixelPortError` naming the port and closes the handle, so ``reopen()`` works once the
adapter is back.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

try:
    import termios

    _PORT_ERRORS: tuple[type[BaseException], ...] = (OSError, termios.error)
except ImportError:  # pragma: no cover - not POSIX: pyserial raises OSError subclasses only
    _PORT_ERRORS = (OSError,)

import numpy as np

from hardware.interface import FloatArray

log = logging.getLogger(__name__)

ADDR_DRIVE_MODE = 10
ADDR_OPERATING_MODE = 11
ADDR_SECONDARY_ID = 12
ADDR_TORQUE_ENABLE = 64
ADDR_HARDWARE_ERROR = 70
ADDR_GOAL_CURRENT = 102
ADDR_GOAL_POSITION = 116
ADDR_PRESENT_CURRENT = 126
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
STATE_START, STATE_LENGTH = 126, 10
"""Present current (2) + velocity (4) + position (4): one contiguous sync read."""

MODE_CURRENT = 0
MODE_VELOCITY = 1
MODE_POSITION = 3
MODE_EXTENDED_POSITION = 4
MODE_CURRENT_POSITION = 5
MODE_PWM = 16
OPERATING_MODES = {
    0: "current",
    1: "velocity",
    3: "position",
    4: "extended position",
    5: "current-based position",
    16: "PWM",
}

TICKS_PER_TURN = 4096
CENTER_TICKS = 2048
VELOCITY_UNIT_RPM = 0.229
CURRENT_UNIT_A = 0.00269
"""X-series Present_Current unit (2.69 mA)."""

MODEL_NAMES = {1120: "XM540-W270", 1020: "XM430-W350", 1060: "XL430-W250", 1070: "XC430-W150"}
"""Model numbers of the servos RoboMatch uses (the Model_Number register, address 0)."""

BAUD_RATES = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)
"""Baud rates X-series servos support (factory default 57600; RoboMatch uses 1000000)."""

_PKT_ID = 4
_PKT_ERROR = 8
"""Offsets in a Protocol 2.0 status packet: the ID, then the error byte (parameters follow it)."""

HARDWARE_ERROR_BITS = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}


def ticks_to_radians(ticks: int | float, reverse: bool = False) -> float:
    """Servo ticks -> radians, 2048 = 0. ``reverse`` flips the sign for a joint mounted backwards
    whose servo is not itself set to reverse mode (Drive_Mode bit 0 already does this in the servo)."""
    rad = (float(ticks) - CENTER_TICKS) * 2.0 * math.pi / TICKS_PER_TURN
    return -rad if reverse else rad


def radians_to_ticks(rad: float, reverse: bool = False) -> int:
    """Radians -> servo ticks (rounded), the inverse of ``ticks_to_radians``."""
    r = -rad if reverse else rad
    return round(r * TICKS_PER_TURN / (2.0 * math.pi) + CENTER_TICKS)


def describe_hardware_error(bits: int) -> str:
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if bits & (1 << bit)]
    return ", ".join(names) if names else f"0x{bits:02x}"


def _describe_port_error(exc: BaseException) -> str:
    """``termios.error(5, 'Input/output error')`` -> 'Input/output error (errno 5)'; others as they print."""
    args: tuple[Any, ...] = exc.args
    if len(args) == 2 and isinstance(args[0], int) and isinstance(args[1], str):
        return f"{args[1]} (errno {args[0]})"
    return str(exc) or type(exc).__name__


class DynamixelError(RuntimeError):
    """A bus or servo failure; the message names the port and the servo."""


class DynamixelTimeoutError(DynamixelError):
    """A servo did not answer."""


class DynamixelPortError(DynamixelError):
    """The serial port itself failed or vanished (the U2D2 unplugged); ``reopen()`` once it is back."""


class DynamixelHardwareError(DynamixelError):
    """A servo reports a hardware error (it has shut its torque off)."""

    def __init__(self, message: str, dxl_id: int, bits: int) -> None:
        super().__init__(message)
        self.dxl_id = dxl_id
        self.bits = bits


@dataclass(frozen=True)
class MotorState:
    """One sync read of a group of servos, in SI units, ordered like the IDs asked for."""

    position: FloatArray
    """radians"""
    velocity: FloatArray
    """rad/s"""
    current: FloatArray
    """amperes"""
    t: float


def _signed(value: int, size: int) -> int:
    bits = 8 * size
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


class DynamixelBus:
    """One Protocol 2.0 bus. ``open()`` it, use it, ``close()`` it (or ``with bus:``)."""

    def __init__(
        self,
        port: str,
        baudrate: int = 1_000_000,
        retries: int = 2,
        latency_ms: float = 16.0,
        yield_cpu: bool = True,
        cycle_budget_s: float | None = 0.02,
    ) -> None:
        self.port_name = port
        self.yield_cpu = yield_cpu
        """Sleep 0.1 ms between empty polls while waiting for a reply (the SDK alone spins a core)."""
        self.latency_ms = latency_ms
        """Reply-time margin per transaction (the USB adapter's latency timer; the SDK assumes 16 ms)."""
        self.baudrate = baudrate
        self.retries = retries
        self.cycle_budget_s = cycle_budget_s
        """Time one sync read may take, retry included (None: retry regardless of time). A lost reply is
        only noticed after the reply timeout (2 x latency_ms + 2 ms), so it can be retried within 20 ms
        only with a short latency timer (the U2D2's set to 1-4 ms)."""
        self._lock = threading.RLock()
        self._port: Any = None
        self._packet: Any = None
        self._sdk: Any = None
        self.reverse: dict[int, bool] = {}
        """Software direction flips per ID (for joints whose servo is not in reverse Drive_Mode)."""
        self.reboots = 0
        self.lost: str | None = None
        """Why the port was lost (None while it is fine); cleared by a successful (re)open."""
        self.read_retries = 0
        """Sync reads that succeeded only on a retry."""
        self._read_s: dict[tuple[tuple[int, ...], int, int], float] = {}
        """Typical duration of a successful sync read, per (ids, address, size)."""

    # connection ----------------------------------------------------------------------------

    def open(self) -> DynamixelBus:
        import dynamixel_sdk as sdk

        self._sdk = sdk
        latency = self.latency_ms
        nap = 0.0001 if self.yield_cpu else 0.0

        class _Port(sdk.PortHandler):  # type: ignore[misc, name-defined]
            def setPacketTimeout(self, packet_length: int) -> None:
                self.packet_start_time = self.getCurrentTime()
                self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * latency + 2.0

            def readPort(self, length: int) -> bytes:
                # the SDK polls this in a tight loop while it waits for a reply; yielding the CPU for
                # 0.1 ms when nothing has arrived keeps that wait from burning a whole core
                data: bytes = self.ser.read(length)
                if not data and nap:
                    time.sleep(nap)
                return data

        if self.baudrate not in BAUD_RATES:
            raise DynamixelError(
                f"cannot use {self.baudrate} baud on {self.port_name!r}: X-series servos support "
                f"{', '.join(map(str, BAUD_RATES))} (RoboMatch uses 1000000, the factory default is 57600)"
            )
        port = _Port(self.port_name)
        port.baudrate = self.baudrate
        try:
            ok = port.openPort()
        except Exception as exc:  # pyserial raises SerialException / OSError subclasses
            raise DynamixelError(
                f"cannot open the Dynamixel port {self.port_name!r}: {exc}. Check that the U2D2 is plugged in "
                "and that the config names the right device (e.g. /dev/ttyDXL_left or /dev/ttyUSB0)"
            ) from exc
        if not ok:
            with contextlib.suppress(Exception):
                port.closePort()
            raise DynamixelError(f"cannot set {self.baudrate} baud on {self.port_name!r}; X-series use 1000000")
        with self._lock:
            self._port = port
            self._packet = sdk.PacketHandler(2.0)
            self.lost = None
        log.info("opened Dynamixel bus %s at %d baud", self.port_name, self.baudrate)
        return self

    def reopen(self) -> DynamixelBus:
        """Close whatever is left of the port and open it again (after the U2D2 was unplugged and is back)."""
        self.close()
        return self.open()

    def close(self) -> None:
        with self._lock:
            if self._port is not None:
                try:
                    self._port.closePort()
                except Exception:  # closing must never raise on an exit path
                    log.exception("closing %s", self.port_name)
                self._port = None

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def __enter__(self) -> DynamixelBus:
        return self.open() if not self.is_open else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _need(self) -> tuple[Any, Any, Any]:
        if self._port is None:
            if self.lost is not None:
                raise DynamixelPortError(
                    f"the Dynamixel port {self.port_name} was lost ({self.lost}); plug the U2D2 back in and "
                    "call reopen() (RealRobot.clear_fault() does it for the arms)"
                )
            raise DynamixelError(f"the Dynamixel bus {self.port_name!r} is not open; call open() first")
        return self._port, self._packet, self._sdk

    @contextlib.contextmanager
    def _io(self, what: str) -> Iterator[tuple[Any, Any, Any]]:
        """One exclusive use of the port; a serial-level failure closes it and raises ``DynamixelPortError``."""
        with self._lock:
            port, packet, sdk = self._need()
            # the lock makes this bus's transactions exclusive, so a set busy flag can only be left over
            # from a transaction that an exception cut short: without this, every later call reads "Port is in use!"
            port.is_using = False
            try:
                yield port, packet, sdk
            except _PORT_ERRORS as exc:
                self._lose(what, exc)

    def _lose(self, what: str, exc: BaseException) -> NoReturn:
        port, self._port = self._port, None
        self.lost = _describe_port_error(exc)
        if port is not None:
            port.is_using = False
            with contextlib.suppress(Exception):
                port.closePort()
        log.error("lost the Dynamixel port %s during %s: %s", self.port_name, what, self.lost)
        raise DynamixelPortError(
            f"lost the Dynamixel port {self.port_name} during {what} ({self.lost}): the U2D2 was unplugged, lost "
            "power or its USB link failed. Plug it back in, then call reopen() (RealRobot.clear_fault() does it "
            "for the arms)"
        ) from exc

    # result checking -----------------------------------------------------------------------

    def _check(self, dxl_id: int, what: str, result: int, error: int) -> None:
        port, packet, sdk = self._need()
        if result == sdk.COMM_RX_TIMEOUT:
            raise DynamixelTimeoutError(
                f"servo ID {dxl_id} on {self.port_name} did not answer ({what}): check its power, its cable "
                "and that the ID in the config is right"
            )
        if result != sdk.COMM_SUCCESS:
            raise DynamixelError(
                f"{what} of servo ID {dxl_id} on {self.port_name} failed: {packet.getTxRxResult(result)}"
            )
        if error & 0x80:
            bits = self._read_raw(dxl_id, ADDR_HARDWARE_ERROR, 1)
            raise DynamixelHardwareError(
                f"servo ID {dxl_id} on {self.port_name} reports a hardware error ({describe_hardware_error(bits)}); "
                "it has turned its torque off and needs a reboot",
                dxl_id,
                bits,
            )
        if error & 0x7F:
            raise DynamixelError(
                f"servo ID {dxl_id} on {self.port_name} refused {what}: {packet.getRxPacketError(error)}"
            )

    def _retry(self, dxl_id: int, what: str, call: Any) -> Any:
        """Run ``call(port, packet)`` (returning (value, result, error)); retry corrupt packets and one lost
        reply, then check."""
        _, _, sdk = self._need()
        value, result, error = None, sdk.COMM_TX_FAIL, 0
        timeouts = 0
        for attempt in range(self.retries + 1):
            with self._io(what) as (port, packet, _):
                value, result, error = call(port, packet)
            if result == sdk.COMM_RX_TIMEOUT:
                timeouts += 1
                if timeouts > 1:
                    break  # a servo that misses two replies in a row is not answering
            elif result not in (sdk.COMM_RX_CORRUPT, sdk.COMM_TX_FAIL, sdk.COMM_RX_FAIL) and not (
                result == sdk.COMM_SUCCESS and error & 0x7F == 3
            ):
                break
            log.debug("%s of ID %d on %s: attempt %d failed (%s)", what, dxl_id, self.port_name, attempt + 1, result)
        if result == sdk.COMM_RX_CORRUPT:
            raise DynamixelError(
                f"{what} of servo ID {dxl_id} on {self.port_name}: corrupt replies (CRC) {self.retries + 1} times; "
                "check the cable, the baud rate and for a second adapter on the same bus"
            )
        self._check(dxl_id, what, result, error)
        return value

    # single-servo access -------------------------------------------------------------------

    def _read_raw(self, dxl_id: int, address: int, size: int) -> int:
        with self._io(f"read of address {address}") as (port, packet, _):
            fn = {1: packet.read1ByteTxRx, 2: packet.read2ByteTxRx, 4: packet.read4ByteTxRx}[size]
            value, result, _error = fn(port, dxl_id, address)
        if result != self._sdk.COMM_SUCCESS:
            raise DynamixelError(f"reading address {address} of servo ID {dxl_id} on {self.port_name} failed")
        return int(value)

    def ping(self, dxl_id: int) -> int:
        """The servo's model number; a clear error if it does not answer."""
        model: int = self._retry(dxl_id, "ping", lambda port, packet: packet.ping(port, dxl_id))
        return model

    def read(self, dxl_id: int, address: int, size: int, signed: bool = False) -> int:
        if size not in (1, 2, 4):
            raise ValueError(f"register size must be 1, 2 or 4 bytes, got {size}")

        def call(port: Any, packet: Any) -> Any:
            fn = {1: packet.read1ByteTxRx, 2: packet.read2ByteTxRx, 4: packet.read4ByteTxRx}[size]
            return fn(port, dxl_id, address)

        value = int(self._retry(dxl_id, f"read of address {address}", call))
        return _signed(value, size) if signed else value

    def write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        if size not in (1, 2, 4):
            raise ValueError(f"register size must be 1, 2 or 4 bytes, got {size}")
        raw = int(value) & ((1 << (8 * size)) - 1)

        def call(port: Any, packet: Any) -> Any:
            fn = {1: packet.write1ByteTxRx, 2: packet.write2ByteTxRx, 4: packet.write4ByteTxRx}[size]
            return (None, *fn(port, dxl_id, address, raw))

        self._retry(dxl_id, f"write of address {address}", call)

    # group access --------------------------------------------------------------------------

    def sync_read(self, ids: Sequence[int], address: int, size: int) -> dict[int, bytes]:
        """One sync read: the raw bytes of ``size`` at ``address`` from every ID, in one bus transaction.

        A lost, wrong-ID or corrupt status packet is retried when the retry fits in ``cycle_budget_s``
        (measured from the start of this read, with the typical duration of a good read as the cost of
        the retry); otherwise it raises at once. The retry waits for its reply as long as the first try
        did: a good reply comes in the usual time, and cutting the wait short would turn a slightly late
        one into a stopped robot (so a read that fails twice takes up to two reply timeouts).
        """
        ids = list(ids)
        key = (tuple(ids), address, size)
        budget = self.cycle_budget_s
        t0 = time.monotonic()
        corrupt = lost = 0
        with self._lock:
            while True:
                t_try = time.monotonic()
                with self._io("sync read") as (port, packet, sdk):
                    result = packet.syncReadTx(port, address, size, ids, len(ids), False)
                    if result != sdk.COMM_SUCCESS:
                        raise DynamixelError(f"sync read on {self.port_name}: {packet.getTxRxResult(result)}")
                    out: dict[int, bytes] = {}
                    failed: tuple[int, int, list[int]] | None = None
                    for dxl_id in ids:
                        data, result, error, strays = self._read_rx(port, packet, sdk, dxl_id, size)
                        if result in (sdk.COMM_RX_CORRUPT, sdk.COMM_RX_TIMEOUT):
                            failed = (dxl_id, result, strays)
                            break
                        self._check(dxl_id, "sync read", result, error)
                        out[dxl_id] = data
                now = time.monotonic()
                if failed is None:
                    took = now - t_try
                    typical = self._read_s.get(key)
                    self._read_s[key] = took if typical is None else 0.8 * typical + 0.2 * took
                    if corrupt or lost:
                        self.read_retries += 1
                        log.info("sync read on %s succeeded on retry (%.1f ms)", self.port_name, (now - t0) * 1e3)
                    return out
                dxl_id, result, strays = failed
                is_corrupt = result == sdk.COMM_RX_CORRUPT
                tries_left = corrupt < self.retries if is_corrupt else lost < min(1, self.retries)
                expected = self._read_s.get(key, self._estimate_read_s(len(ids), size))
                used = now - t0
                fits = budget is None or used + expected <= budget
                if not (tries_left and fits):
                    raise self._sync_read_error(dxl_id, is_corrupt, strays, corrupt + lost + 1, used, fits)
                if is_corrupt:
                    corrupt += 1
                else:
                    lost += 1
                log.warning(
                    "sync read on %s: %s from servo ID %d; retrying (%.1f ms used)",
                    self.port_name,
                    "corrupt reply" if is_corrupt else "no reply",
                    dxl_id,
                    used * 1e3,
                )
                # the rest of the chain's replies may still be arriving: let them drain
                time.sleep(0.002)
                with self._io("sync read") as (port, _, _):
                    port.clearPort()

    def _read_rx(self, port: Any, packet: Any, sdk: Any, dxl_id: int, size: int) -> tuple[bytes, int, int, list[int]]:
        """The status packet of ``dxl_id`` in a sync read; packets from other IDs are skipped and listed."""
        strays: list[int] = []
        while True:
            rx, result = packet.rxPacket(port, False)
            if result != sdk.COMM_SUCCESS:
                return b"", result, 0, strays
            if rx[_PKT_ID] == dxl_id:
                return bytes(rx[_PKT_ERROR + 1 : _PKT_ERROR + 1 + size]), result, int(rx[_PKT_ERROR]), strays
            strays.append(int(rx[_PKT_ID]))

    def _estimate_read_s(self, n: int, size: int) -> float:
        """A sync read's duration before one has been measured: its bytes on the wire plus 1 ms."""
        return ((14 + n) + n * (11 + size)) * 10.0 / self.baudrate + 0.001

    def _sync_read_error(
        self, dxl_id: int, corrupt: bool, strays: list[int], attempts: int, used: float, fits: bool
    ) -> DynamixelError:
        tries = f"{attempts} attempt{'s' if attempts > 1 else ''}"
        if not fits and self.cycle_budget_s is not None:
            tries += f"; no retry: {used * 1e3:.0f} ms of the {self.cycle_budget_s * 1e3:.0f} ms cycle budget were used"
        if corrupt:
            return DynamixelError(
                f"sync read on {self.port_name}: corrupt reply (CRC) from servo ID {dxl_id} ({tries}); check the "
                "cable and the baud rate"
            )
        stray = (
            f"; status packets from ID {', '.join(map(str, sorted(set(strays))))} came instead (two servos with "
            "one ID, or a garbled ID byte)"
            if strays
            else ""
        )
        return DynamixelTimeoutError(
            f"servo ID {dxl_id} on {self.port_name} did not answer (sync read, {tries}{stray}): check its power, "
            "its cable and that the ID in the config is right"
        )

    def sync_write(self, address: int, size: int, values: Mapping[int, int]) -> None:
        """One sync write of ``size`` bytes at ``address``: ID -> value (no replies on the bus)."""
        with self._io("sync write") as (port, packet, sdk):
            group = sdk.GroupSyncWrite(port, packet, address, size)
            for dxl_id, value in values.items():
                raw = int(value) & ((1 << (8 * size)) - 1)
                group.addParam(dxl_id, list(raw.to_bytes(size, "little")))
            result = group.txPacket()
        if result != sdk.COMM_SUCCESS:
            raise DynamixelError(f"sync write on {self.port_name} failed: {packet.getTxRxResult(result)}")

    # higher-level operations ---------------------------------------------------------------

    def read_state(self, ids: Sequence[int]) -> MotorState:
        """Positions (rad), velocities (rad/s), currents (A) of ``ids`` in one sync read."""
        raw = self.sync_read(ids, STATE_START, STATE_LENGTH)
        n = len(ids)
        pos, vel, cur = np.zeros(n), np.zeros(n), np.zeros(n)
        for k, dxl_id in enumerate(ids):
            b = raw[dxl_id]
            c = int.from_bytes(b[0:2], "little", signed=True)
            v = int.from_bytes(b[2:6], "little", signed=True)
            p = int.from_bytes(b[6:10], "little", signed=True)
            rev = self.reverse.get(dxl_id, False)
            pos[k] = ticks_to_radians(p, rev)
            vel[k] = (-1 if rev else 1) * v * VELOCITY_UNIT_RPM * 2.0 * math.pi / 60.0
            cur[k] = c * CURRENT_UNIT_A
        return MotorState(pos, vel, cur, time.monotonic())

    def write_positions(self, targets: Mapping[int, float]) -> None:
        """Goal positions (rad) for several servos in one sync write."""
        ticks = {i: radians_to_ticks(r, self.reverse.get(i, False)) for i, r in targets.items()}
        self.sync_write(ADDR_GOAL_POSITION, 4, ticks)

    def set_torque(self, ids: Iterable[int], enabled: bool) -> None:
        for dxl_id in ids:
            self.write(dxl_id, ADDR_TORQUE_ENABLE, 1, 1 if enabled else 0)

    def torque_enabled(self, dxl_id: int) -> bool:
        return bool(self.read(dxl_id, ADDR_TORQUE_ENABLE, 1))

    def _eeprom_write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        """EEPROM registers accept writes only with torque off: turn it off, write, restore."""
        was_on = self.torque_enabled(dxl_id)
        if was_on:
            self.write(dxl_id, ADDR_TORQUE_ENABLE, 1, 0)
        self.write(dxl_id, address, size, value)
        if was_on:
            self.write(dxl_id, ADDR_TORQUE_ENABLE, 1, 1)

    def set_operating_mode(self, dxl_id: int, mode: int) -> None:
        if mode not in OPERATING_MODES:
            raise ValueError(f"operating mode {mode} is not one of {OPERATING_MODES}")
        if self.read(dxl_id, ADDR_OPERATING_MODE, 1) != mode:
            self._eeprom_write(dxl_id, ADDR_OPERATING_MODE, 1, mode)

    def set_drive_mode_reverse(self, dxl_id: int, reverse: bool) -> None:
        """Drive_Mode bit 0: the servo itself counts the other way round (positions are then mirrored)."""
        current = self.read(dxl_id, ADDR_DRIVE_MODE, 1)
        wanted = (current | 1) if reverse else (current & ~1)
        if wanted != current:
            self._eeprom_write(dxl_id, ADDR_DRIVE_MODE, 1, wanted)

    def set_shadow(self, shadow_id: int, master_id: int) -> None:
        """Make ``shadow_id`` follow every write to ``master_id`` (Secondary_ID), as Interbotix pairs do."""
        if self.read(shadow_id, ADDR_SECONDARY_ID, 1) != master_id:
            self._eeprom_write(shadow_id, ADDR_SECONDARY_ID, 1, master_id)

    def scan(self) -> dict[int, tuple[int, int]]:
        """Every servo on the chain, by one broadcast ping: ID -> (model number, firmware version).

        Takes about 0.8 s at 1 Mbps (the ping waits for every possible ID); an empty result means no
        servo answered at this baud rate.
        """
        with self._io("broadcast ping") as (port, packet, sdk):
            found, result = packet.broadcastPing(port)
        if result not in (sdk.COMM_SUCCESS, sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT):
            raise DynamixelError(f"broadcast ping on {self.port_name} failed: {packet.getTxRxResult(result)}")
        if result == sdk.COMM_RX_CORRUPT:
            log.warning("broadcast ping on %s: some replies were corrupt; the list may be incomplete", self.port_name)
        return {int(i): (int(v[0]), int(v[1])) for i, v in sorted(found.items())}

    def hardware_error(self, dxl_id: int) -> int:
        """Hardware_Error_Status bits (read without raising on the alert it is asked about)."""
        return self._read_raw(dxl_id, ADDR_HARDWARE_ERROR, 1)

    def reboot(self, dxl_id: int, wait_s: float = 0.5, timeout_s: float = 3.0) -> None:
        """Reboot a servo (clears a hardware error; RAM, torque included, goes back to defaults)."""
        with self._io(f"reboot of servo ID {dxl_id}") as (port, packet, sdk):
            result, error = packet.reboot(port, dxl_id)
        if result not in (sdk.COMM_SUCCESS, sdk.COMM_RX_TIMEOUT):
            raise DynamixelError(f"reboot of servo ID {dxl_id} on {self.port_name}: {packet.getTxRxResult(result)}")
        deadline = time.monotonic() + timeout_s
        time.sleep(min(wait_s, timeout_s))
        while True:
            try:
                self.ping(dxl_id)
                break
            except DynamixelError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.reboots += 1
        log.warning("rebooted servo ID %d on %s", dxl_id, self.port_name)

    def recover(self, dxl_id: int, mode: int | None = None, torque: bool = True) -> None:
        """Reboot a servo that reports a hardware error and restore its mode and torque."""
        bits = self.hardware_error(dxl_id)
        log.warning(
            "servo ID %d on %s: hardware error %s; rebooting", dxl_id, self.port_name, describe_hardware_error(bits)
        )
        self.reboot(dxl_id)
        if mode is not None:
            self.set_operating_mode(dxl_id, mode)
        if torque:
            self.set_torque([dxl_id], True)
