"""A Dynamixel Protocol 2.0 bus on dynamixel-sdk: sync read/write, modes, torque, shadows, reboot.

One ``DynamixelBus`` per U2D2 adapter (one per arm on RoboMatch). Every failure names the port,
the servo ID and what to check, because the usual causes (a loose cable, a wrong ID in a
config, a servo in hardware-error shutdown) are fixed by a person at the robot.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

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


class DynamixelError(RuntimeError):
    """A bus or servo failure; the message names the port and the servo."""


class DynamixelTimeoutError(DynamixelError):
    """A servo did not answer."""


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
        self, port: str, baudrate: int = 1_000_000, retries: int = 2, latency_ms: float = 16.0, yield_cpu: bool = True
    ) -> None:
        self.port_name = port
        self.yield_cpu = yield_cpu
        """Sleep 0.1 ms between empty polls while waiting for a reply (the SDK alone spins a core)."""
        self.latency_ms = latency_ms
        """Reply-time margin per transaction (the USB adapter's latency timer; the SDK assumes 16 ms)."""
        self.baudrate = baudrate
        self.retries = retries
        self._lock = threading.RLock()
        self._port: Any = None
        self._packet: Any = None
        self._sdk: Any = None
        self.reverse: dict[int, bool] = {}
        """Software direction flips per ID (for joints whose servo is not in reverse Drive_Mode)."""
        self.reboots = 0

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

        port = _Port(self.port_name)
        try:
            ok = port.openPort()
        except Exception as exc:  # pyserial raises SerialException / OSError subclasses
            raise DynamixelError(
                f"cannot open the Dynamixel port {self.port_name!r}: {exc}. Check that the U2D2 is plugged in "
                "and that the config names the right device (e.g. /dev/ttyDXL_left or /dev/ttyUSB0)"
            ) from exc
        if not ok or not port.setBaudRate(self.baudrate):
            raise DynamixelError(f"cannot set {self.baudrate} baud on {self.port_name!r}; X-series use 1000000")
        self._port = port
        self._packet = sdk.PacketHandler(2.0)
        log.info("opened Dynamixel bus %s at %d baud", self.port_name, self.baudrate)
        return self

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
            raise DynamixelError(f"the Dynamixel bus {self.port_name!r} is not open; call open() first")
        return self._port, self._packet, self._sdk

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
        """Run ``call`` (returning (value, result, error)); retry corrupt packets, then check."""
        port, packet, sdk = self._need()
        value, result, error = None, sdk.COMM_TX_FAIL, 0
        for attempt in range(self.retries + 1):
            value, result, error = call()
            if result not in (sdk.COMM_RX_CORRUPT, sdk.COMM_TX_FAIL, sdk.COMM_RX_FAIL) and not (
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
        port, packet, _ = self._need()
        fn = {1: packet.read1ByteTxRx, 2: packet.read2ByteTxRx, 4: packet.read4ByteTxRx}[size]
        with self._lock:
            value, result, _error = fn(port, dxl_id, address)
        if result != self._sdk.COMM_SUCCESS:
            raise DynamixelError(f"reading address {address} of servo ID {dxl_id} on {self.port_name} failed")
        return int(value)

    def ping(self, dxl_id: int) -> int:
        """The servo's model number; a clear error if it does not answer."""
        port, packet, _ = self._need()
        with self._lock:
            model: int = self._retry(dxl_id, "ping", lambda: packet.ping(port, dxl_id))
        return model

    def read(self, dxl_id: int, address: int, size: int, signed: bool = False) -> int:
        port, packet, _ = self._need()
        fn = {1: packet.read1ByteTxRx, 2: packet.read2ByteTxRx, 4: packet.read4ByteTxRx}[size]
        with self._lock:
            value = int(self._retry(dxl_id, f"read of address {address}", lambda: fn(port, dxl_id, address)))
        return _signed(value, size) if signed else value

    def write(self, dxl_id: int, address: int, size: int, value: int) -> None:
        port, packet, _ = self._need()
        fn = {1: packet.write1ByteTxRx, 2: packet.write2ByteTxRx, 4: packet.write4ByteTxRx}[size]
        raw = int(value) & ((1 << (8 * size)) - 1)
        with self._lock:
            self._retry(dxl_id, f"write of address {address}", lambda: (None, *fn(port, dxl_id, address, raw)))

    # group access --------------------------------------------------------------------------

    def sync_read(self, ids: Sequence[int], address: int, size: int) -> dict[int, bytes]:
        """One sync read: the raw bytes of ``size`` at ``address`` from every ID, in one bus transaction."""
        port, packet, sdk = self._need()
        ids = list(ids)
        param = list(ids)
        last: DynamixelError | None = None
        with self._lock:
            for _attempt in range(self.retries + 1):
                result = packet.syncReadTx(port, address, size, param, len(param), False)
                if result != sdk.COMM_SUCCESS:
                    raise DynamixelError(f"sync read on {self.port_name}: {packet.getTxRxResult(result)}")
                out: dict[int, bytes] = {}
                last = None
                for dxl_id in ids:
                    data, result, error = packet.readRx(port, dxl_id, size)
                    if result == sdk.COMM_RX_CORRUPT:
                        last = DynamixelError(
                            f"sync read on {self.port_name}: corrupt reply (CRC) from servo ID {dxl_id} "
                            f"{self.retries + 1} times; check the cable and the baud rate"
                        )
                        break
                    self._check(dxl_id, "sync read", result, error)
                    out[dxl_id] = bytes(data)
                if last is None:
                    return out
                # the rest of the chain's replies may still be arriving: let them drain
                time.sleep(0.002)
                port.clearPort()
        assert last is not None
        raise last

    def sync_write(self, address: int, size: int, values: Mapping[int, int]) -> None:
        """One sync write of ``size`` bytes at ``address``: ID -> value (no replies on the bus)."""
        port, packet, sdk = self._need()
        group = sdk.GroupSyncWrite(port, packet, address, size)
        for dxl_id, value in values.items():
            raw = int(value) & ((1 << (8 * size)) - 1)
            group.addParam(dxl_id, list(raw.to_bytes(size, "little")))
        with self._lock:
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

    def hardware_error(self, dxl_id: int) -> int:
        """Hardware_Error_Status bits (read without raising on the alert it is asked about)."""
        return self._read_raw(dxl_id, ADDR_HARDWARE_ERROR, 1)

    def reboot(self, dxl_id: int, wait_s: float = 0.5, timeout_s: float = 3.0) -> None:
        """Reboot a servo (clears a hardware error; RAM, torque included, goes back to defaults)."""
        port, packet, sdk = self._need()
        with self._lock:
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
