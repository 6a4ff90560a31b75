"""A chain of emulated Dynamixel X-series servos behind a pseudo-terminal, speaking Protocol 2.0.

The driver opens the pty's slave path exactly as it would open ``/dev/ttyUSB0``; the emulator
reads real instruction packets from the master side and answers with real status packets
(CRC-16, byte stuffing). It implements ping, read, write, reboot, sync read and sync write, the
control-table registers the drivers use, torque and EEPROM locking, Secondary_ID shadow motors,
Drive_Mode reverse, hardware errors (alert bit until reboot), and fault injection: a servo that
stops answering, corrupted status CRCs, lost status packets, status packets with a wrong ID, and
the adapter being unplugged and plugged back in (``unplug()`` / ``replug()``; give ``link`` a
path and the driver can open that stable name, like a udev symlink, across replugs).

Run one for a manual session with ``python -m hardware.real.emulators.dynamixel --ids 1 2 3``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import select
import threading
import time
import tty
from collections.abc import Iterable

from hardware.real import protocol2 as p2

log = logging.getLogger(__name__)

ADDR_MODEL = 0
ADDR_ID = 7
ADDR_BAUD = 8
ADDR_DRIVE_MODE = 10
ADDR_OPERATING_MODE = 11
ADDR_SECONDARY_ID = 12
ADDR_TORQUE = 64
ADDR_HW_ERROR = 70
ADDR_GOAL_POSITION = 116
ADDR_PRESENT_CURRENT = 126
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
ADDR_VOLTAGE = 144
ADDR_TEMPERATURE = 146
TABLE_SIZE = 256
EEPROM_END = 64

MODEL_NUMBERS = {"XM540-W270": 1120, "XM430-W350": 1020, "XL430-W250": 1060, "XC430-W150": 1070}


def _put(table: bytearray, addr: int, size: int, value: int) -> None:
    table[addr : addr + size] = int(value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")


def _get(table: bytearray, addr: int, size: int, signed: bool = False) -> int:
    return int.from_bytes(table[addr : addr + size], "little", signed=signed)


class EmulatedServo:
    """One servo: a control table plus a motor that tracks its goal while torque is on."""

    def __init__(self, dxl_id: int, model: str = "XM430-W350") -> None:
        self.table = bytearray(TABLE_SIZE)
        self.model = model
        self.answering = True
        self.motor_ticks = 2048.0
        """Physical shaft position in the un-reversed frame."""
        self._factory(dxl_id)
        self._last_ticks = self.motor_ticks

    def _factory(self, dxl_id: int) -> None:
        t = self.table
        _put(t, ADDR_MODEL, 2, MODEL_NUMBERS.get(self.model, 1020))
        _put(t, 6, 1, 48)  # firmware version
        _put(t, ADDR_ID, 1, dxl_id)
        _put(t, ADDR_BAUD, 1, 3)
        _put(t, 9, 1, 0)
        _put(t, ADDR_OPERATING_MODE, 1, 3)
        _put(t, ADDR_SECONDARY_ID, 1, 255)
        _put(t, 48, 4, 4095)
        _put(t, 52, 4, 0)
        _put(t, 68, 1, 2)  # status return level: answer everything
        _put(t, 84, 2, 800)
        _put(t, ADDR_VOLTAGE, 2, 120)
        _put(t, ADDR_TEMPERATURE, 1, 35)
        self._sync_present()

    @property
    def dxl_id(self) -> int:
        return self.table[ADDR_ID]

    @property
    def secondary_id(self) -> int:
        return self.table[ADDR_SECONDARY_ID]

    @property
    def reversed(self) -> bool:
        return bool(self.table[ADDR_DRIVE_MODE] & 1)

    @property
    def torque(self) -> bool:
        return bool(self.table[ADDR_TORQUE])

    @property
    def hardware_error(self) -> int:
        return self.table[ADDR_HW_ERROR]

    def _to_servo_frame(self, motor_ticks: float) -> int:
        return round(4096 - motor_ticks) if self.reversed else round(motor_ticks)

    def _to_motor_frame(self, servo_ticks: int) -> float:
        return float(4096 - servo_ticks) if self.reversed else float(servo_ticks)

    def _sync_present(self) -> None:
        _put(self.table, ADDR_PRESENT_POSITION, 4, self._to_servo_frame(self.motor_ticks))

    def set_position(self, servo_ticks: int) -> None:
        """Move the shaft by hand (a leader arm the operator moves), in the servo's own frame."""
        self.motor_ticks = self._to_motor_frame(servo_ticks)
        self._sync_present()

    def present_position(self) -> int:
        return _get(self.table, ADDR_PRESENT_POSITION, 4, signed=True)

    def step(self, dt: float) -> None:
        """Advance the motor: with torque on in a position mode it reaches its goal at once."""
        mode = self.table[ADDR_OPERATING_MODE]
        if self.torque and mode in (3, 4, 5) and not self.hardware_error:
            goal = _get(self.table, ADDR_GOAL_POSITION, 4, signed=True)
            self.motor_ticks = self._to_motor_frame(goal)
        moved = self.motor_ticks - self._last_ticks
        self._last_ticks = self.motor_ticks
        if dt > 0:
            rpm = (moved / 4096.0) / dt * 60.0
            vel = round(rpm / 0.229) * (-1 if self.reversed else 1)
            _put(self.table, ADDR_PRESENT_VELOCITY, 4, vel)
        _put(self.table, ADDR_PRESENT_CURRENT, 2, 40 if self.torque else 0)
        self._sync_present()

    def inject_hardware_error(self, bits: int = 0x20) -> None:
        """Raise a hardware error (default overload): torque drops, replies carry the alert bit."""
        self.table[ADDR_HW_ERROR] = bits
        self.table[ADDR_TORQUE] = 0

    def reboot(self) -> None:
        """Reboot: RAM registers back to defaults (torque off, error cleared); EEPROM kept."""
        eeprom = bytes(self.table[:EEPROM_END])
        goal_motor = self.motor_ticks
        self.table = bytearray(TABLE_SIZE)
        self.table[:EEPROM_END] = eeprom
        _put(self.table, 68, 1, 2)
        _put(self.table, 84, 2, 800)
        _put(self.table, ADDR_VOLTAGE, 2, 120)
        _put(self.table, ADDR_TEMPERATURE, 1, 35)
        self.motor_ticks = goal_motor
        self._sync_present()
        _put(self.table, ADDR_GOAL_POSITION, 4, self.present_position())

    def error_byte(self) -> int:
        return p2.ERR_ALERT if self.hardware_error else 0

    def read(self, addr: int, size: int) -> tuple[int, bytes]:
        if addr < 0 or size <= 0 or addr + size > TABLE_SIZE:
            return p2.ERR_ACCESS, b""
        return self.error_byte(), bytes(self.table[addr : addr + size])

    def write(self, addr: int, data: bytes) -> int:
        if addr < 0 or addr + len(data) > TABLE_SIZE:
            return p2.ERR_ACCESS
        if addr < EEPROM_END and self.torque:
            return p2.ERR_ACCESS  # EEPROM is locked while torque is on
        if addr <= ADDR_TORQUE < addr + len(data) and data[ADDR_TORQUE - addr] and self.hardware_error:
            return p2.ERR_ACCESS | self.error_byte()  # torque cannot come back before a reboot
        enabling = addr <= ADDR_TORQUE < addr + len(data) and bool(data[ADDR_TORQUE - addr]) and not self.torque
        self.table[addr : addr + len(data)] = data
        if addr <= ADDR_DRIVE_MODE < addr + len(data):
            self._sync_present()  # the shaft stays still; its reported position flips
        if enabling and not addr <= ADDR_GOAL_POSITION < addr + len(data):
            _put(self.table, ADDR_GOAL_POSITION, 4, self.present_position())  # hold where it is
        return self.error_byte()


class DynamixelChainEmulator:
    """Servos on one bus, served on a pty from a background thread (``port`` is the slave path)."""

    def __init__(self, servos: Iterable[EmulatedServo], tick_s: float = 0.02, link: str | None = None) -> None:
        self.servos: dict[int, EmulatedServo] = {}
        for s in servos:
            if s.dxl_id in self.servos:
                raise ValueError(f"two emulated servos have ID {s.dxl_id}")
            self.servos[s.dxl_id] = s
        self.tick_s = tick_s
        self.corrupt_next = 0
        """Number of upcoming status packets to send with a wrong CRC."""
        self.drop_next = 0
        """Number of upcoming status packets lost on the wire (never sent)."""
        self.wrong_id_next = 0
        """Number of upcoming status packets sent with the ID ``stray_id`` instead of the servo's."""
        self.stray_id = 200
        self.plugged = True
        self.received: list[p2.Packet] = []
        self.bad_crc_received = 0
        self.faults: list[str] = []
        """Packets the emulator could not handle (ignored, as a servo would)."""
        self.lock = threading.RLock()
        self.link = link
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last = time.monotonic()
        self._open_pty()
        self.port = link if link is not None else self.pty_path
        """The path the driver opens: ``link`` if given, else the pty's slave device."""

    def _open_pty(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.pty_path = os.ttyname(self._slave)
        self._parser = p2.PacketParser()
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link)
            os.symlink(self.pty_path, self.link)

    @classmethod
    def interbotix_arm(cls, role: str = "follower", link: str | None = None) -> DynamixelChainEmulator:
        """Nine servos with the Interbotix IDs and models of a ViperX-300 follower or WidowX-250 leader."""
        if role == "follower":
            models = ["XM540-W270"] * 7 + ["XM430-W350"] * 2
        elif role == "leader":
            models = ["XM430-W350"] * 7 + ["XL430-W250", "XC430-W150"]
        else:
            raise ValueError(f"role must be 'follower' or 'leader', got {role!r}")
        return cls((EmulatedServo(i + 1, m) for i, m in enumerate(models)), link=link)

    def start(self) -> DynamixelChainEmulator:
        self._stop = threading.Event()  # each serving thread has its own, so an old one can never be revived
        self._thread = threading.Thread(
            target=self._run, args=(self._stop,), name=f"dxl-emulator {self.port}", daemon=True
        )
        self._thread.start()
        return self

    def _shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        with self.lock:
            self._close_fds()
        if self.link is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link)

    def _close_fds(self) -> None:
        fds, self._master, self._slave = (self._master, self._slave), -1, -1  # never closed twice
        for fd in fds:
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)

    def close(self) -> None:
        self._shutdown()

    def unplug(self) -> None:
        """The USB adapter is pulled out: the pty goes away (its master closed, ``link`` unlinked).

        The master is closed first, at once, as a vanishing adapter would: an open driver then fails on
        its next transfer (or the one in flight) with an I/O error, never with a mere missing reply.
        The servos keep their state (they have their own supply).
        """
        with self.lock:  # not in the middle of answering a packet; the serving thread sees the stop before the fd
            self._stop.set()
            self._close_fds()
        self._shutdown()
        self.plugged = False

    def replug(self) -> None:
        """The adapter is plugged back in: a new pty (``link`` points at it again) served by a new thread."""
        if self.plugged:
            raise RuntimeError("replug() without unplug()")
        self._open_pty()
        if self.link is None:
            self.port = self.pty_path
        self.plugged = True
        self.start()

    def __enter__(self) -> DynamixelChainEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], self.tick_s)
            except (OSError, ValueError):
                return
            with self.lock:  # unplug() closes the pty under this lock: past the check below, the fd is still ours
                if stop.is_set():
                    return
                self._step_all()
                if not ready:
                    continue
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    data = b""
                for pkt in self._parser.feed(data):
                    try:
                        reply = self.handle(pkt)
                        if reply:
                            os.write(self._master, reply)
                    except Exception as exc:  # a malformed packet must not kill the bus: real servos ignore it
                        self.faults.append(f"{type(exc).__name__}: {exc} (packet {pkt})")
                        log.warning("emulator on %s ignored a packet: %s", self.port, exc)
            if not data:
                time.sleep(self.tick_s)

    def _step_all(self) -> None:
        with self.lock:
            now = time.monotonic()
            for s in self.servos.values():
                s.step(now - self._last)
            self._last = now

    def _status(self, servo: EmulatedServo, error: int, params: bytes = b"") -> bytes:
        if self.drop_next > 0:
            self.drop_next -= 1
            return b""
        dxl_id = servo.dxl_id
        if self.wrong_id_next > 0:
            self.wrong_id_next -= 1
            dxl_id = self.stray_id
        corrupt = self.corrupt_next > 0
        if corrupt:
            self.corrupt_next -= 1
        return p2.build_status(dxl_id, error, params, corrupt=corrupt)

    def _targets(self, dxl_id: int) -> list[EmulatedServo]:
        """Servos that act on a write to ``dxl_id``: itself and those with it as Secondary_ID."""
        return [s for s in self.servos.values() if s.answering and (s.dxl_id == dxl_id or s.secondary_id == dxl_id)]

    def handle(self, pkt: p2.Packet) -> bytes:
        """Apply one instruction packet; returns the bytes the chain answers (possibly none)."""
        with self.lock:
            self._step_all()  # motors move between packets, so a read sees the last write's effect
            self.received.append(pkt)
            if len(self.received) > 1000:
                del self.received[:500]
            servo = self.servos.get(pkt.dxl_id)
            if not pkt.crc_ok:
                self.bad_crc_received += 1
                if servo is not None and servo.answering:
                    return self._status(servo, p2.ERR_CRC | servo.error_byte())
                return b""
            inst, prm = pkt.instruction, pkt.params
            if inst == p2.INST_SYNC_READ:
                addr, size = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
                out = bytearray()
                for i in prm[4:]:
                    s = self.servos.get(i)
                    if s is None or not s.answering:
                        break  # the next servos wait for this one's reply and never send theirs
                    err, data = s.read(addr, size)
                    out += self._status(s, err, data)
                return bytes(out)
            if inst == p2.INST_SYNC_WRITE:
                addr, size = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
                body = prm[4:]
                for k in range(0, len(body) - size, size + 1):
                    for s in self._targets(body[k]):
                        s.write(addr, body[k + 1 : k + 1 + size])
                return b""
            if pkt.dxl_id == p2.BROADCAST_ID:
                if inst == p2.INST_PING:
                    return b"".join(self._ping(s) for s in self.servos.values() if s.answering)
                if inst == p2.INST_WRITE:
                    for s in self.servos.values():
                        if s.answering:
                            s.write(prm[0] | prm[1] << 8, prm[2:])
                return b""
            if inst == p2.INST_WRITE:
                addr = prm[0] | prm[1] << 8
                for s in self._targets(pkt.dxl_id):
                    if s is not servo:
                        s.write(addr, prm[2:])
            if servo is None or not servo.answering:
                return b""
            if inst == p2.INST_PING:
                return self._ping(servo)
            if inst == p2.INST_READ:
                err, data = servo.read(prm[0] | prm[1] << 8, prm[2] | prm[3] << 8)
                return self._status(servo, err, data)
            if inst == p2.INST_WRITE:
                return self._status(servo, servo.write(prm[0] | prm[1] << 8, prm[2:]))
            if inst == p2.INST_REBOOT:
                servo.reboot()
                return self._status(servo, 0)
            return self._status(servo, p2.ERR_INSTRUCTION | servo.error_byte())

    def _ping(self, servo: EmulatedServo) -> bytes:
        return self._status(servo, servo.error_byte(), bytes(servo.table[0:2]) + bytes(servo.table[6:7]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Serve emulated Dynamixel servos on a pty.")
    parser.add_argument("--ids", type=int, nargs="*", default=None, help="servo IDs (default: an Interbotix arm)")
    parser.add_argument("--role", choices=["follower", "leader"], default="follower")
    args = parser.parse_args(argv)
    if args.ids:
        emu = DynamixelChainEmulator(EmulatedServo(i) for i in args.ids)
    else:
        emu = DynamixelChainEmulator.interbotix_arm(args.role)
    with emu:
        # the one line a launcher reads to find the port
        os.write(1, f"{emu.port}\n".encode())
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
