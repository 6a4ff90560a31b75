"""IMU readers for the end effectors and the foot pedals: WitMotion WT901 and Bosch BNO055.

Both give w-first unit quaternions with w >= 0 (q and -q are the same rotation; the sign is fixed
so that recorded quaternions are continuous enough to learn from).

WT901: a stream of 11-byte packets ``0x55, type, 4 x int16 LE, checksum`` (sum of the first 10
bytes & 0xFF). The parser keeps a buffer, checks every checksum and resynchronises byte by byte
after garbage, so a glitch on the serial line costs one packet and never a wrong value.

BNO055: in NDOF fusion mode (OPR_MODE 0x3D = 0x0C) the quaternion is at registers 0x20-0x27
(W, X, Y, Z int16 LE, 1/2^14). Registers are reached through a ``RegisterBus`` (the chip's UART
protocol is provided; an I2C bus fits the same two methods).
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from hardware.interface import FloatArray

log = logging.getLogger(__name__)

G = 9.80665
WT_ACCEL = 0x51
WT_GYRO = 0x52
WT_ANGLE = 0x53
WT_QUAT = 0x59
WT_TYPES = {0x50, WT_ACCEL, WT_GYRO, WT_ANGLE, 0x54, 0x55, 0x56, 0x57, 0x58, WT_QUAT, 0x5A}


def canonical(q: FloatArray) -> FloatArray:
    """Unit quaternion, w-first, with w >= 0 (for w = 0 the first non-zero part positive); identity for zero."""
    arr = np.asarray(q, dtype=np.float64).reshape(4)
    n = float(np.linalg.norm(arr))
    if n < 1e-9 or not math.isfinite(n):
        return np.array([1.0, 0.0, 0.0, 0.0])
    arr = arr / n
    if arr[0] < 0:
        return -arr
    if arr[0] == 0.0:
        # a half turn (w = 0) has two w >= 0 forms: keep the one whose first non-zero component is positive
        nz = np.flatnonzero(arr)
        if nz.size and arr[nz[0]] < 0:
            return -arr
    return arr


def quat_from_euler(roll: float, pitch: float, yaw: float) -> FloatArray:
    """ZYX Euler angles (rad) -> w-first quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return canonical(
        np.array(
            [
                cr * cp * cy + sr * sp * sy,
                sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy,
                cr * cp * sy - sr * sp * cy,
            ]
        )
    )


def wt901_checksum(data: bytes) -> int:
    return sum(data[:10]) & 0xFF


def wt901_packet(kind: int, values: tuple[int, int, int, int]) -> bytes:
    """Encode one WT901 packet (what the emulator streams)."""
    body = bytes([0x55, kind]) + struct.pack("<4h", *values)
    return body + bytes([wt901_checksum(body)])


@dataclass
class ImuSample:
    """The latest reading of one IMU; fields are None until their packet type has arrived."""

    quat: FloatArray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    gyro: FloatArray = field(default_factory=lambda: np.zeros(3))
    """rad/s"""
    accel: FloatArray = field(default_factory=lambda: np.zeros(3))
    """m/s^2"""
    euler: FloatArray = field(default_factory=lambda: np.zeros(3))
    """roll, pitch, yaw (rad)"""
    t: float = -math.inf
    """monotonic time of the last orientation update"""
    has_quat: bool = False


class Wt901Parser:
    """Bytes in, decoded packets applied to an ``ImuSample``; counts what it had to throw away."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.sample = ImuSample()
        self.packets = 0
        self.bad_checksums = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes, t: float | None = None) -> int:
        """Parse what can be parsed; returns the number of good packets in this call."""
        now = time.monotonic() if t is None else t
        self._buf.extend(data)
        good = 0
        buf = self._buf
        i = 0
        while len(buf) - i >= 11:
            if buf[i] != 0x55 or buf[i + 1] not in WT_TYPES:
                i += 1
                self.skipped_bytes += 1
                continue
            pkt = bytes(buf[i : i + 11])
            if wt901_checksum(pkt) != pkt[10]:
                self.bad_checksums += 1
                i += 1  # resync: the real packet may start inside this one
                self.skipped_bytes += 1
                continue
            self._apply(pkt, now)
            good += 1
            i += 11
        del buf[:i]
        self.packets += good
        return good

    def _apply(self, pkt: bytes, t: float) -> None:
        kind = pkt[1]
        a, b, c, d = struct.unpack("<4h", pkt[2:10])
        s = self.sample
        if kind == WT_ACCEL:
            s.accel = np.array([a, b, c]) / 32768.0 * 16.0 * G
        elif kind == WT_GYRO:
            s.gyro = np.radians(np.array([a, b, c]) / 32768.0 * 2000.0)
        elif kind == WT_ANGLE:
            s.euler = np.radians(np.array([a, b, c]) / 32768.0 * 180.0)
            if not s.has_quat:
                s.quat = quat_from_euler(*s.euler)
                s.t = t
        elif kind == WT_QUAT:
            s.quat = canonical(np.array([a, b, c, d]) / 32768.0)
            s.has_quat = True
            s.t = t


class Wt901Reader:
    """A WT901 on a serial port, read by a background thread; ``latest()`` is the newest sample."""

    def __init__(self, port: str, baudrate: int = 115200, name: str = "imu", serial_factory: Any = None) -> None:
        self.port = port
        self.baudrate = baudrate
        self.name = name
        self._factory = serial_factory
        self._serial: Any = None
        self.parser = Wt901Parser()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None

    def connect(self) -> None:
        import serial

        factory = self._factory or serial.Serial
        try:
            self._serial = factory(self.port, self.baudrate, timeout=0.05)
        except Exception as exc:  # SerialException / OSError
            raise OSError(
                f"IMU {self.name!r}: cannot open serial port {self.port!r} ({exc}); check the cable and the "
                "port in the config"
            ) from exc
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"wt901 {self.name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._serial.read(256)
            except Exception as exc:  # a pulled cable: keep the last sample (it goes stale) and say why
                self.error = f"IMU {self.name!r} on {self.port}: {exc}"
                log.error("%s", self.error)
                return
            if data:
                with self._lock:
                    self.parser.feed(data)

    def latest(self) -> ImuSample:
        with self._lock:
            s = self.parser.sample
            return ImuSample(s.quat.copy(), s.gyro.copy(), s.accel.copy(), s.euler.copy(), s.t, s.has_quat)

    def wait_for_data(self, timeout_s: float = 1.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.latest().t == -math.inf:
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"IMU {self.name!r} on {self.port} sent no valid WT901 packet within {timeout_s} s "
                    "(check the baud rate and that the device is a WT901)"
                )
            time.sleep(0.01)

    def disconnect(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._serial is not None:
            self._serial.close()
            self._serial = None


class RegisterBus(Protocol):
    """Byte-register access to a chip (UART or I2C)."""

    def read(self, register: int, length: int) -> bytes: ...

    def write(self, register: int, data: bytes) -> None: ...


class Bno055Uart:
    """The BNO055 UART protocol: write ``AA 00 reg len data`` -> ``EE 01``; read ``AA 01 reg len`` -> ``BB len data``."""

    def __init__(self, serial_port: Any, retries: int = 3) -> None:
        self.serial = serial_port
        self.retries = retries

    def _exchange(self, request: bytes, expect_data: bool) -> bytes:
        last = b""
        for _ in range(self.retries + 1):
            self.serial.reset_input_buffer()
            self.serial.write(request)
            head = self.serial.read(2)
            last = head
            if len(head) < 2:
                continue
            if expect_data and head[0] == 0xBB:
                data = bytes(self.serial.read(head[1]))
                if len(data) == head[1]:
                    return data
            elif not expect_data and head[0] == 0xEE and head[1] == 0x01:
                return b""
            # 0xEE 0x07 (bus over-run) and the like: the datasheet says to retry
        raise OSError(f"BNO055 did not answer {request.hex(' ')} properly (last reply {last.hex(' ') or 'none'})")

    def read(self, register: int, length: int) -> bytes:
        return self._exchange(bytes([0xAA, 0x01, register, length]), expect_data=True)

    def write(self, register: int, data: bytes) -> None:
        self._exchange(bytes([0xAA, 0x00, register, len(data)]) + data, expect_data=False)


BNO_CHIP_ID = 0x00
BNO_CHIP_ID_VALUE = 0xA0
BNO_OPR_MODE = 0x3D
BNO_MODE_CONFIG = 0x00
BNO_MODE_NDOF = 0x0C
BNO_QUAT = 0x20
BNO_GYRO = 0x14


class Bno055:
    """A BNO055 in NDOF fusion mode, read on demand."""

    def __init__(self, bus: RegisterBus, name: str = "imu") -> None:
        self.bus = bus
        self.name = name

    def connect(self) -> None:
        chip = self.bus.read(BNO_CHIP_ID, 1)
        if chip[:1] != bytes([BNO_CHIP_ID_VALUE]):
            raise OSError(f"IMU {self.name!r}: chip id {chip.hex()} is not a BNO055 (0xa0)")
        self.bus.write(BNO_OPR_MODE, bytes([BNO_MODE_CONFIG]))
        time.sleep(0.02)
        self.bus.write(BNO_OPR_MODE, bytes([BNO_MODE_NDOF]))
        time.sleep(0.01)

    def quaternion(self) -> FloatArray:
        w, x, y, z = struct.unpack("<4h", self.bus.read(BNO_QUAT, 8))
        return canonical(np.array([w, x, y, z]) / 16384.0)

    def gyro(self) -> FloatArray:
        """Angular rate (rad/s; the chip's default unit is 1/16 deg/s)."""
        gx, gy, gz = struct.unpack("<3h", self.bus.read(BNO_GYRO, 6))
        return np.radians(np.array([gx, gy, gz]) / 16.0)

    def latest(self) -> ImuSample:
        return ImuSample(quat=self.quaternion(), gyro=self.gyro(), t=time.monotonic(), has_quat=True)

    def disconnect(self) -> None:
        """Nothing to release: the register bus belongs to whoever opened it."""
