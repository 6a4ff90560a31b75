"""Emulated IMUs: a WT901 byte stream on a pty (with optional garbage) and a BNO055 UART peer.

``Wt901Emulator`` writes real WT901 packets (acceleration, angular rate, angles, quaternion) at a
fixed rate into a pseudo-terminal whose slave path the reader opens like a USB serial port; noise
bytes and corrupted packets can be mixed in. ``Bno055SerialEmulator`` is a serial-port object that
answers the BNO055 UART register protocol from an emulated register file.
"""

from __future__ import annotations

import math
import os
import struct
import threading
import tty

import numpy as np

from hardware.interface import FloatArray
from hardware.real.imu import WT_ACCEL, WT_ANGLE, WT_GYRO, WT_QUAT, canonical, wt901_packet


def wt901_frame(quat: FloatArray, gyro_dps: FloatArray, accel_g: FloatArray, euler_deg: FloatArray) -> bytes:
    """One update: four WT901 packets (accel, gyro, angles, quaternion)."""

    def i16(x: float) -> int:
        return max(-32768, min(32767, round(x)))

    a = tuple(i16(v / 16.0 * 32768.0) for v in accel_g) + (0,)
    g = tuple(i16(v / 2000.0 * 32768.0) for v in gyro_dps) + (0,)
    e = tuple(i16(v / 180.0 * 32768.0) for v in euler_deg) + (0,)
    q = tuple(i16(v * 32767.0) for v in canonical(quat))
    return b"".join(
        [
            wt901_packet(WT_ACCEL, a),  # type: ignore[arg-type]
            wt901_packet(WT_GYRO, g),  # type: ignore[arg-type]
            wt901_packet(WT_ANGLE, e),  # type: ignore[arg-type]
            wt901_packet(WT_QUAT, q),  # type: ignore[arg-type]
        ]
    )


class Wt901Emulator:
    """Streams WT901 packets for a settable orientation into a pty at ``rate_hz``."""

    def __init__(self, rate_hz: float = 100.0, garbage_every: int = 0, seed: int = 0) -> None:
        self.rate_hz = rate_hz
        self.garbage_every = garbage_every
        """Every N-th update is preceded by random bytes and followed by a corrupted packet (0 = never)."""
        self.rng = np.random.default_rng(seed)
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])
        self.gyro_dps = np.zeros(3)
        self.accel_g = np.array([0.0, 0.0, 1.0])
        self.euler_deg = np.zeros(3)
        self.paused = False
        self.updates = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lock = threading.Lock()

    def set_pitch(self, pitch_rad: float) -> None:
        """Orientation: a pure pitch (rotation about y), as a foot pedal tilts."""
        with self.lock:
            self.quat = np.array([math.cos(pitch_rad / 2), 0.0, math.sin(pitch_rad / 2), 0.0])
            self.euler_deg = np.array([0.0, math.degrees(pitch_rad), 0.0])

    def frame(self) -> bytes:
        with self.lock:
            data = wt901_frame(self.quat, self.gyro_dps, self.accel_g, self.euler_deg)
        self.updates += 1
        if self.garbage_every and self.updates % self.garbage_every == 0:
            noise = bytes(self.rng.integers(0, 256, size=int(self.rng.integers(1, 30)), dtype=np.uint8))
            bad = bytearray(wt901_packet(WT_QUAT, (0, 32767, 0, 0)))
            bad[10] ^= 0x5A  # a wrong checksum: the values inside must never be used
            data = noise + b"\x55" + data + bytes(bad)
        return data

    def start(self) -> Wt901Emulator:
        self._thread = threading.Thread(target=self._run, name="wt901-emulator", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.wait(period):
            if self.paused:
                continue
            try:
                os.write(self._master, self.frame())
            except OSError:
                return

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                continue

    def __enter__(self) -> Wt901Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


class Bno055SerialEmulator:
    """A serial-port stand-in that speaks the BNO055 UART protocol over an emulated register file."""

    def __init__(self) -> None:
        self.registers = bytearray(0x80)
        self.registers[0x00] = 0xA0
        self.set_quaternion(np.array([1.0, 0.0, 0.0, 0.0]))
        self._out = bytearray()
        self.overrun_next = 0
        """Answer the next N requests with ``EE 07`` (receive over-run), which the driver must retry."""

    def set_quaternion(self, q: FloatArray, sign: float = 1.0) -> None:
        """Store q (w-first) as the chip does, optionally negated (the chip may report either sign)."""
        v = np.asarray(q, dtype=np.float64) / np.linalg.norm(q) * sign
        self.registers[0x20:0x28] = struct.pack("<4h", *(max(-32768, min(32767, round(x * 16384))) for x in v))

    @property
    def mode(self) -> int:
        return self.registers[0x3D]

    def reset_input_buffer(self) -> None:
        self._out.clear()

    def write(self, data: bytes) -> int:
        if self.overrun_next > 0:
            self.overrun_next -= 1
            self._out += b"\xee\x07"
            return len(data)
        if len(data) >= 4 and data[0] == 0xAA:
            op, reg, n = data[1], data[2], data[3]
            if op == 0x01:
                self._out += bytes([0xBB, n]) + bytes(self.registers[reg : reg + n])
            elif op == 0x00:
                self.registers[reg : reg + n] = data[4 : 4 + n]
                self._out += b"\xee\x01"
        return len(data)

    def read(self, n: int) -> bytes:
        out = bytes(self._out[:n])
        del self._out[:n]
        return out

    def close(self) -> None:
        """Nothing to release (there is no device behind it)."""


class Bno055PtyEmulator:
    """A BNO055 in UART mode behind a pty: requests are parsed from the byte stream and answered."""

    def __init__(self) -> None:
        self.chip = Bno055SerialEmulator()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._buf = bytearray()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> Bno055PtyEmulator:
        self._thread = threading.Thread(target=self._run, name="bno055-emulator", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], 0.02)
            if not ready:
                continue
            try:
                self._buf += os.read(self._master, 256)
            except OSError:
                continue
            while True:
                start = self._buf.find(b"\xaa")
                if start < 0:
                    self._buf.clear()
                    break
                del self._buf[:start]
                if len(self._buf) < 4:
                    break
                need = 4 + (self._buf[3] if self._buf[1] == 0x00 else 0)
                if len(self._buf) < need:
                    break
                request = bytes(self._buf[:need])
                del self._buf[:need]
                self.chip.write(request)
                reply = self.chip.read(2 + 255)
                if reply:
                    os.write(self._master, reply)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                continue

    def __enter__(self) -> Bno055PtyEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
