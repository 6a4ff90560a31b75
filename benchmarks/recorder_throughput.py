"""Episode recorder throughput: steps per second with three 480x640 cameras, raw and JPEG, vs 50 Hz.

Each step is one ``EpisodeWriter.add`` with three camera frames plus the low-dimensional arrays;
the closing write + fsync + rename is timed separately (it happens once per episode, after the
robot has stopped). Frames are structured synthetic images (gradients, blocks and sensor-like
noise), which JPEG-compress about like camera frames; pure random noise would be a worst case.

    .venv/bin/python benchmarks/recorder_throughput.py [--steps 300] [--size 480x640]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hardware.episodes import EpisodeWriter
from hardware.interface import CAMERA_NAMES, Action, Observation

BUDGET_HZ = 50.0


def frames(n: int, h: int, w: int, rng: np.random.Generator) -> list[np.ndarray]:
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for k in range(n):
        img = np.zeros((h, w, 3), dtype=np.float32)
        img[..., 0] = 90 + 60 * np.sin(xx / 37.0 + k * 0.05)
        img[..., 1] = 120 + 50 * np.cos(yy / 29.0)
        img[..., 2] = (xx + yy + 3 * k) % 256 * 0.5
        img[h // 3 : h // 2, w // 4 + k % 40 : w // 2 + k % 40] = (200, 40, 40)
        img += rng.normal(0, 3.0, size=img.shape)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def run(
    compress: str, steps: int, h: int, w: int, directory: Path, threads: int | None = None
) -> tuple[float, float, int]:
    rng = np.random.default_rng(0)
    pool = {cam: frames(16, h, w, rng) for cam in CAMERA_NAMES}
    writer = EpisodeWriter(directory, task="bench", compress=compress, cameras=CAMERA_NAMES, encode_threads=threads)  # type: ignore[arg-type]
    t0 = time.perf_counter()
    for i in range(steps):
        obs = Observation.at_rest(
            rng.normal(size=14), t=i * 0.02, images={cam: pool[cam][i % 16] for cam in CAMERA_NAMES}
        )
        writer.add(obs, Action(qpos=obs.qpos))
    t_add = time.perf_counter() - t0
    t1 = time.perf_counter()
    path = writer.close()
    t_close = time.perf_counter() - t1
    size = path.stat().st_size
    path.unlink()
    return steps / t_add, t_close, size


def naive(steps: int, h: int, w: int, directory: Path) -> float:
    """Baseline: the plain h5py way, ``dataset[i] = frame`` into pre-sized chunked datasets."""
    import h5py

    rng = np.random.default_rng(0)
    pool = frames(16, h, w, rng)
    path = directory / "naive.hdf5"
    with h5py.File(path, "w") as f:
        ds = [f.create_dataset(c, (steps, h, w, 3), np.uint8, chunks=(1, h, w, 3)) for c in CAMERA_NAMES]
        t0 = time.perf_counter()
        for i in range(steps):
            for d in ds:
                d[i] = pool[i % 16]
        rate = steps / (time.perf_counter() - t0)
    path.unlink()
    return rate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--size", default="480x640")
    ap.add_argument("--dir", default=None, help="where to write (default: a temporary directory)")
    args = ap.parse_args()
    h, w = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        print(
            f"recorder throughput: 3 cameras at {h}x{w}, {args.steps} steps, budget {BUDGET_HZ:.0f} Hz, pid {os.getpid()}"
        )
        base = naive(args.steps, h, w, Path(tmp))
        print(
            f"  baseline (plain h5py slice writes, raw): {base:7.1f} steps/s  ratio to 50 Hz {base / BUDGET_HZ:5.2f}x"
        )
        for compress, threads in (("none", None), ("jpeg", 1), ("jpeg", None)):
            rate, t_close, size = run(compress, args.steps, h, w, Path(tmp), threads)
            label = compress if compress == "none" else f"jpeg/{'1 thread' if threads == 1 else 'threads'}"
            print(
                f"  {label:>15}: {rate:7.1f} steps/s ({3 * rate:7.1f} frames/s)  ratio to 50 Hz budget {rate / BUDGET_HZ:5.2f}x"
                f"  | {1000 / rate:5.1f} ms/step | close {t_close * 1000:6.0f} ms | {size / args.steps / 1e6:5.2f} MB/step"
                f" | vs baseline {rate / base:4.2f}x"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
