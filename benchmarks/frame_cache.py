"""Training data loading with and without the frame cache, in one run: what a training start costs
before its first step (decode + crop + resize every camera frame of its segments, vs reading the
prepared frames back from ``skills.frame_cache``).

By default it records a few scripted transfer_cube episodes (240x320 JPEG, the paper's three
cameras) into a temporary folder; ``--data`` times your own episodes instead.

    .venv/bin/python benchmarks/frame_cache.py [--data DIR] [--episodes 4] [--subtask grasp_cube]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

from skills.data import episode_paths, load_segments
from skills.pvedp.config import preset

CAMERAS = ("cam_high", "cam_left_wrist", "cam_right_wrist")


def timed_load(paths: list[Path], subtask: str, cache: Path | None) -> tuple[float, int]:
    cfg = preset("cpu-crop")
    t0 = time.perf_counter()
    segs = load_segments(paths, CAMERAS, cfg.image_size, subtask=subtask, crops=dict(cfg.crops), cache_dir=cache)
    return time.perf_counter() - t0, sum(len(s) for s in segs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="episodes to load (default: record --episodes into a temp folder)")
    ap.add_argument("--episodes", type=int, default=4, help="episodes to record or to use from --data (default 4)")
    ap.add_argument("--subtask", default="grasp_cube", help="segment to load (default grasp_cube)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="frame-cache-bench-") as tmp:
        if args.data:
            paths = episode_paths(args.data)[: args.episodes]
        else:
            from hardware.teleop.collect import collect

            print(f"recording {args.episodes} transfer_cube episodes (3 cameras, 240x320 JPEG) ...", flush=True)
            collect(
                "transfer_cube",
                args.episodes,
                Path(tmp) / "demos",
                cameras=CAMERAS,
                image_size=(240, 320),
                compress="jpeg",
            )
            paths = episode_paths(Path(tmp) / "demos")
        cache = Path(tmp) / "cache"
        cold, steps = timed_load(paths, args.subtask, None)
        timed_load(paths, args.subtask, cache)  # fills the cache
        warm, _ = timed_load(paths, args.subtask, cache)
        frames = steps * len(CAMERAS)
        print(f"{len(paths)} episodes, {steps} {args.subtask} steps x {len(CAMERAS)} cameras (cpu-crop, 64x96)")
        print(f"  decoded every time: {cold:7.2f} s  ({1e3 * cold / frames:.2f} ms a frame)")
        print(f"  from the cache:     {warm:7.2f} s  ({1e3 * warm / frames:.3f} ms a frame)")
        print(
            f"  speed-up: {cold / warm:.0f}x; 200 such episodes: {200 * cold / len(paths):.0f} s -> {200 * warm / len(paths):.1f} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
