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


def cycle_times(port: str, cycles: int, yield_cpu: bool) -> tuple[np.ndarray, float]:
    bus = DynamixelBus(port, latency_ms=50.0, yield_cpu=yield_cpu).open()
    ids = list(JOINT_IDS)
    bus.set_torque(ids, True)
    times = []
    c0, w0 = time.process_time(), time.perf_counter()
    for k in range(cycles):
        t0 = time.perf_counter()
        bus.read_state(ids)
        bus.write_positions({i: float(0.1 * np.sin(k / 50.0)) for i in ids})
        times.append((time.perf_counter() - t0) * 1000)
        time.sleep(0.002)  # the rest of a control step
    cpu = (time.process_time() - c0) / (time.perf_counter() - w0)
    bus.close()
    return np.array(times[10:]), cpu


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
        print(
            f"dynamixel cycle (sync read 7 servos + sync write 7 goals) vs emulator on {port}, {args.cycles - 10} cycles"
        )
        means = {}
        for label, yield_cpu in (("SDK busy-wait port (baseline)", False), ("ours (yields while waiting)", True)):
            t, cpu = cycle_times(port, args.cycles, yield_cpu)
            means[yield_cpu] = t.mean()
            print(
                f"  {label:>30}: mean {t.mean():.2f} ms  p50 {np.median(t):.2f}  p99 {np.percentile(t, 99):.2f}"
                f"  max {t.max():.2f} ms | {t.mean() / BUDGET_MS:.3f} of the 20 ms budget | driver CPU {cpu:.0%} of a core"
            )
        print(f"  ratio baseline/ours (mean cycle): {means[False] / means[True]:.2f}")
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
