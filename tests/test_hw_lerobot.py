"""LeRobot v3.0 export: written, then read back with pyarrow and OpenCV."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
from hw_fixtures import make_action, make_obs

from hardware.episodes import EpisodeReader, EpisodeWriter
from hardware.lerobot import export_lerobot

CAMS = ("cam_high", "cam_left_wrist")


def test_export_reads_back(tmp_path: Path) -> None:
    src = tmp_path / "eps"
    rng = np.random.default_rng(3)
    lengths = (7, 5)
    for n in lengths:
        with EpisodeWriter(src, task="clean_trash", cameras=CAMS) as w:
            for i in range(n):
                w.add(make_obs(i, rng, CAMS), make_action(rng))
                if i == 2:
                    w.mark_subtask_end("grasp")
            w.mark_subtask_end("move")
    out = export_lerobot(src, tmp_path / "lerobot")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 50.0 and info["total_episodes"] == 2 and info["total_frames"] == 12
    assert info["features"]["observation.images.cam_high"]["shape"] == [3, 48, 64]
    assert info["features"]["action"]["shape"] == [16]

    data = pq.read_table(out / info["data_path"].format(chunk_index=0, file_index=0)).to_pydict()
    assert len(data["index"]) == 12
    assert data["episode_index"] == [0] * 7 + [1] * 5
    assert data["frame_index"][7:] == list(range(5))
    subtasks = pq.read_table(out / "meta" / "subtasks.parquet").to_pydict()["subtask"]
    assert [subtasks[i] for i in data["subtask_index"][:7]] == ["grasp"] * 3 + ["move"] * 4
    with EpisodeReader(src / "episode_000001.hdf5") as r:
        np.testing.assert_allclose(np.array(data["observation.state"][7:]), r.qpos, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(
            np.array(data["action"][7:]), np.concatenate([r.action, r.base_action], 1), rtol=1e-6, atol=1e-6
        )
        expected_last = r.image("cam_left_wrist", -1)

    eps = pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert eps["length"] == list(lengths)
    assert eps["dataset_from_index"] == [0, 7] and eps["dataset_to_index"] == [7, 12]
    key = "observation.images.cam_left_wrist"
    assert eps[f"videos/{key}/from_timestamp"][1] == pytest.approx(7 / 50)
    assert pq.read_table(out / "meta" / "tasks.parquet").to_pydict()["task"] == ["clean_trash"]

    cap = cv2.VideoCapture(str(out / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    cap.release()
    assert len(frames) == 12
    assert np.abs(frames[-1].astype(int) - expected_last.astype(int)).mean() < 12
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert len(stats["observation.state"]["mean"]) == 14
    assert np.array(stats[key]["mean"]).shape == (3, 1, 1)


def test_export_refuses_an_empty_directory_and_a_used_target(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no complete episodes"):
        export_lerobot(tmp_path, tmp_path / "out")
    rng = np.random.default_rng(0)
    with EpisodeWriter(tmp_path / "eps", task="t") as w:
        w.add(make_obs(0, rng), make_action(rng))
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("x")
    with pytest.raises(FileExistsError, match="not empty"):
        export_lerobot(tmp_path / "eps", tmp_path / "used")
