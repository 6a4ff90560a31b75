"""Dynamixel read + write cycle time against the servo emulator (a separate process on a pty) vs 20 ms.

One cycle is what a follower arm does every control step: one sync read of present current,
velocity and position of its 7 commanded servos, then one sync write of 7 goal positions. The
emulator runs in its own process (as a real bus would not share the driver's interpreter); the
pty has no 1 Mbps wire, so the wire time of real hardware is estimated beside the measurement.

    .venv/bin/python benchmarks/dynamixel_cycle.py [--cycles 500]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hardware.real.arms import JOINT_IDS  # noqa: E402
from hardware.real.dynamixel import DynamixelBus  # noqa: E402

BUDGET_MS = 20.0


def wire_ms(n: int = len(JOINT_IDS), baud: int = 1_000_000) -> float:
    """Bytes on the wire for one cycle at ``baud`` (10 bits a byte), excluding adapter latency."""
    sync_read = 14 + n  # instruction packet
    status = n * (11 + 10)  # one status packet per servo with 10 data bytes
    sync_write = 14 + n * (1 + 4)
    return (sync_read + status + sync_write) * 10 / baud * 1000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=500)
    args = ap.parse_args()
    emu = subprocess.Popen(
        [sys.executable, "-m", "hardware.real.emulators.dynamixel", "--role", "follower"],
        cwd=ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert emu.stdout is not None
        port = emu.stdout.readline().strip()
        bus = DynamixelBus(port, latency_ms=50.0).open()
        ids = list(JOINT_IDS)
        bus.set_torque(ids, True)
        times = []
        for k in range(args.cycles):
            t0 = time.perf_counter()
            state = bus.read_state(ids)
            bus.write_positions({i: float(0.1 * np.sin(k / 50.0)) for i in ids})
            times.append((time.perf_counter() - t0) * 1000)
        bus.close()
        t = np.array(times[10:])
        print(f"dynamixel cycle (sync read 7 servos + sync write 7 goals) vs emulator on {port}, {len(t)} cycles")
        print(
            f"  mean {t.mean():.2f} ms  p50 {np.median(t):.2f} ms  p99 {np.percentile(t, 99):.2f} ms  max {t.max():.2f} ms"
            f"  | ratio of the 20 ms budget used (mean) {t.mean() / BUDGET_MS:.3f}"
        )
        print(f"  last positions {np.round(state.position, 3).tolist()}")
        print(
            f"  real bus estimate: wire {wire_ms():.2f} ms at 1 Mbps per cycle, plus the USB latency timer per read "
            "(16 ms default, 1 ms when set in udev as ALOHA does)"
        )
    finally:
        emu.terminate()
        emu.wait(timeout=5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
