"""Check our LeRobot export with LeRobot 0.4.4 itself (issue 15, item 7).

LeRobot is not a project dependency; it lives in its own virtual environment (BENCHMARKS.md):

    python3 -m venv /tmp/lerobot-venv
    /tmp/lerobot-venv/bin/pip install torch==2.9.1 torchvision==0.24.1 lerobot==0.4.4

Then, from the repository root:

    MUJOCO_GL=egl .venv/bin/python scripts/check_lerobot_export.py --make /tmp/lr_check
    HF_HUB_OFFLINE=1 /tmp/lerobot-venv/bin/python scripts/check_lerobot_export.py --check /tmp/lr_check/lerobot

``--make`` records three tiny transfer_cube episodes in simulation (two 48x64 cameras) and exports
them; ``--check`` opens the export with LeRobot's own reader and asserts what issue 15 lists:
``ds[i]["task"] == "transfer_cube"``, ``meta.get_task_index("transfer_cube") == 0``, subtasks
come back as names, quantile (q01/q99 and q10/q90) normalisation works, and LeRobot's
``delete_episodes`` writes a full ``stats.json`` from the episodes' stats columns.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

LENGTHS = (12, 8, 5)
CAMS = ("cam_high", "cam_left_wrist")


def make(out: Path) -> Path:
    import numpy as np

    from hardware.episodes import EpisodeWriter
    from hardware.interface import Action
    from hardware.lerobot import export_lerobot
    from hardware.sim.robot import SimRobot

    with SimRobot("transfer_cube", seed=0, cameras=CAMS, image_size=(48, 64)) as robot:
        names = [s.name for s in robot.task.subtasks()]
        for ep, n in enumerate(LENGTHS):
            obs = robot.reset(seed=ep)
            with EpisodeWriter(out / "eps", task="transfer_cube", cameras=CAMS) as w:
                for i in range(n):
                    a = Action(qpos=obs.qpos + 0.01 * i, base_vel=np.array([0.05, 0.0]))
                    w.add(obs, a)
                    if i == n // 2:
                        w.mark_subtask_end(names[0])
                    robot.act(a)
                    obs = robot.observe()
                w.mark_subtask_end(names[1])
    return export_lerobot(out / "eps", out / "lerobot")


def check(root: Path) -> dict[str, object]:
    import torch
    from lerobot.configs.types import FeatureType, NormalizationMode
    from lerobot.datasets.dataset_tools import delete_episodes
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.processor.normalize_processor import NormalizerProcessorStep

    report: dict[str, object] = {}
    meta = LeRobotDatasetMetadata("local/robomatch", root=root)
    assert meta.get_task_index("transfer_cube") == 0, meta.tasks
    assert isinstance(meta.fps, int) and meta.fps == 50, meta.fps
    ds = LeRobotDataset("local/robomatch", root=root, video_backend="pyav")
    tasks = {ds[i]["task"] for i in range(len(ds))}
    assert tasks == {"transfer_cube"}, tasks
    subtasks = [ds[i]["subtask"] for i in range(LENGTHS[0])]
    assert all(isinstance(s, str) for s in subtasks) and len(set(subtasks)) == 2, subtasks
    item = ds[3]
    assert tuple(item["observation.images.cam_high"].shape) == (3, 48, 64), item["observation.images.cam_high"].shape
    report["task"], report["subtasks"] = sorted(tasks), sorted(set(subtasks))

    features = dataset_to_policy_features(ds.meta.features)
    for mode in (NormalizationMode.QUANTILES, NormalizationMode.QUANTILE10):
        step = NormalizerProcessorStep.from_lerobot_dataset(
            ds, features=features, norm_map={FeatureType.STATE: mode, FeatureType.ACTION: mode}
        )
        action = torch.stack([ds[i]["action"] for i in range(len(ds))])
        normed = step._normalize_action(action, inverse=False)
        lo_key, hi_key = ("q01", "q99") if mode == NormalizationMode.QUANTILES else ("q10", "q90")
        lo = torch.tensor(ds.meta.stats["action"][lo_key], dtype=torch.float32)
        hi = torch.tensor(ds.meta.stats["action"][hi_key], dtype=torch.float32)
        denom = torch.where(hi == lo, torch.tensor(step.eps), hi - lo)
        expected = 2 * (action - lo) / denom - 1  # [-1, 1] between the two quantiles
        assert torch.isfinite(normed).all()
        assert torch.allclose(normed, expected, rtol=1e-4, atol=1e-3), float((normed - expected).abs().max())
        state = step._normalize_observation({"observation.state": item["observation.state"]}, inverse=False)
        assert torch.isfinite(state["observation.state"]).all()
        report[f"normalised_action_range_{mode.value}"] = [float(normed.min()), float(normed.max())]

    with tempfile.TemporaryDirectory() as tmp:
        smaller = delete_episodes(ds, [0], output_dir=Path(tmp) / "smaller", repo_id="local/smaller")
        stats = json.loads((Path(smaller.root) / "meta" / "stats.json").read_text())
        assert "action" in stats and "q01" in stats["action"], sorted(stats)
        assert "observation.images.cam_high" in stats, sorted(stats)
        assert stats["action"]["count"] == [sum(LENGTHS[1:])], stats["action"]["count"]
        assert smaller.meta.get_task_index("transfer_cube") == 0
        reopened = LeRobotDataset("local/smaller", root=smaller.root, video_backend="pyav")
        assert reopened[0]["task"] == "transfer_cube" and len(reopened) == sum(LENGTHS[1:])
        report["delete_episodes_stats_features"] = len(stats)
    return report


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--make", type=Path, help="record tiny sim episodes and export them here (our venv)")
    g.add_argument("--check", type=Path, help="check an export with LeRobot (LeRobot's venv)")
    args = p.parse_args()
    if args.make is not None:
        sys.stdout.write(f"{make(args.make)}\n")
    else:
        sys.stdout.write(json.dumps({"ok": True, **check(args.check)}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
