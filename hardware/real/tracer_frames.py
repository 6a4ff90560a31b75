"""AgileX Tracer CAN frames (CAN 2.0B, 500 kbps, 11-bit IDs, big-endian fields): encode and decode.

Shared by the driver and the emulator so that both sides agree on every byte.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

ID_MOTION_COMMAND = 0x111
ID_SYSTEM_STATE = 0x211
ID_MOTION_STATE = 0x221
ID_ODOMETRY = 0x311
ID_CONTROL_MODE = 0x421
ID_ERROR_CLEAR = 0x441

MODE_STANDBY = 0x00
"""Standby / remote control: what the base reports after power-on or while the RC transmitter has control."""
MODE_CAN = 0x01
CONTROL_MODES = {MODE_STANDBY: "standby (power-on default, or the RC transmitter in control)", MODE_CAN: "CAN command"}

STATE_NORMAL = 0
STATE_ESTOP = 1
STATE_EXCEPTION = 2
VEHICLE_STATES = {STATE_NORMAL: "normal", STATE_ESTOP: "e-stop", STATE_EXCEPTION: "exception"}


def encode_motion(v: float, omega: float) -> bytes:
    """0x111 / 0x221 payload: int16 mm/s, int16 0.001 rad/s, 4 zero bytes."""
    mm = max(-32768, min(32767, round(v * 1000.0)))
    mrad = max(-32768, min(32767, round(omega * 1000.0)))
    return struct.pack(">hh4x", mm, mrad)


def decode_motion(data: bytes) -> tuple[float, float]:
    mm, mrad = struct.unpack(">hh", bytes(data[:4]))
    return mm / 1000.0, mrad / 1000.0


@dataclass(frozen=True)
class SystemState:
    """0x211: vehicle state, control mode, battery voltage, error code, frame counter."""

    vehicle_state: int
    control_mode: int
    battery_v: float
    error_code: int
    counter: int

    def encode(self) -> bytes:
        return struct.pack(
            ">BBHHBB",
            self.vehicle_state,
            self.control_mode,
            round(self.battery_v * 10.0),
            self.error_code,
            0,
            self.counter & 0xFF,
        )

    @classmethod
    def decode(cls, data: bytes) -> SystemState:
        state, mode, batt, err, _, counter = struct.unpack(">BBHHBB", bytes(data[:8]))
        return cls(state, mode, batt / 10.0, err, counter)


def encode_odometry(left_mm: int, right_mm: int) -> bytes:
    """0x311: int32 left, int32 right wheel distance (mm)."""
    return struct.pack(">ii", int(left_mm), int(right_mm))


def decode_odometry(data: bytes) -> tuple[int, int]:
    left, right = struct.unpack(">ii", bytes(data[:8]))
    return int(left), int(right)
