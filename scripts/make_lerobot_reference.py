"""Write the tiny reference dataset ``tests/data/lerobot_reference`` with LeRobot 0.4.4's own writer.

Run in LeRobot's own virtual environment (BENCHMARKS.md; LeRobot is not a project dependency):

    HF_HUB_OFFLINE=1 /tmp/lerobot-venv/bin/python scripts/make_lerobot_reference.py

Two episodes (6 and 4 frames) of one 48x64 camera, a 14-D state, a 16-D action and a subtask index,
task "transfer_cube", 50 fps, h264. ``tests/test_hw_lerobot.py`` compares our export's schema,
metadata and parquet layouts with it.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "lerobot_reference"


def main() -> int:
    shutil.rmtree(OUT, ignore_errors=True)
    features = {
        "observation.images.cam_high": {
            "dtype": "video",
            "shape": (48, 64, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (14,), "names": [f"joint_{i}" for i in range(14)]},
        "action": {"dtype": "float32", "shape": (16,), "names": [f"action_{i}" for i in range(16)]},
        "subtask_index": {"dtype": "int64", "shape": (1,), "names": None},
    }
    ds = LeRobotDataset.create(
        "local/lerobot_reference", fps=50, features=features, root=OUT, robot_type="robomatch", vcodec="h264"
    )
    rng = np.random.default_rng(0)
    for n in (6, 4):
        for i in range(n):
            img = np.zeros((48, 64, 3), dtype=np.uint8)
            img[..., 0] = 20 * i
            img[..., 1] = np.linspace(0, 255, 64, dtype=np.uint8)[None, :]
            ds.add_frame(
                {
                    "observation.images.cam_high": img,
                    "observation.state": rng.normal(size=14).astype(np.float32),
                    "action": rng.normal(size=16).astype(np.float32),
                    "subtask_index": np.array([0 if i < n // 2 else 1]),
                    "task": "transfer_cube",
                }
            )
        ds.save_episode()
    ds.finalize()
    sys.stdout.write(f"{OUT}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
