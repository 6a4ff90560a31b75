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
    assert info["fps"] == 50 and info["total_episodes"] == 2 and info["total_frames"] == 12
    assert info["features"]["observation.images.cam_high"]["shape"] == [48, 64, 3]
    assert info["features"]["action"]["shape"] == [16]

    data = pq.read_table(out / info["data_path"].format(chunk_index=0, file_index=0)).to_pydict()
    assert len(data["index"]) == 12
    assert data["episode_index"] == [0] * 7 + [1] * 5
    assert data["frame_index"][7:] == list(range(5))
    subtasks = pq.read_table(out / "meta" / "subtasks.parquet").to_pydict()["__index_level_0__"]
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
    assert pq.read_table(out / "meta" / "tasks.parquet").to_pydict()["__index_level_0__"] == ["clean_trash"]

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


# -- the layout LeRobot 0.4.4's own writer produces (issue 15, item 7) ----------------------------------

STAT_KEYS = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
SIM_LENGTHS = (9, 6, 1)  # a one-frame episode takes the "fewer than two samples" path


def _pandas_index(path: Path) -> tuple[list[str], dict[str, list[int]]]:
    """What pandas (so LeRobot's ``load_tasks``) reads: the index values and the remaining columns."""
    table = pq.read_table(path)
    meta = json.loads(table.schema.metadata[b"pandas"])
    [index_column] = meta["index_columns"]
    data = table.to_pydict()
    index = data.pop(index_column)
    return index, data


@pytest.fixture(scope="module")
def sim_export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hardware.interface import Action
    from hardware.sim.robot import SimRobot

    tmp = tmp_path_factory.mktemp("lerobot_sim")
    with SimRobot("transfer_cube", seed=0, cameras=CAMS, image_size=(48, 64)) as robot:
        names = [s.name for s in robot.task.subtasks()]
        for ep, n in enumerate(SIM_LENGTHS):
            obs = robot.reset(seed=ep)
            with EpisodeWriter(tmp / "eps", task="transfer_cube", cameras=CAMS) as w:
                for i in range(n):
                    a = Action(qpos=obs.qpos + 0.01 * i, base_vel=np.array([0.05, 0.0]))
                    w.add(obs, a)
                    if i == n // 2:
                        w.mark_subtask_end(names[0])
                    robot.act(a)
                    obs = robot.observe()
                if n > 1:
                    w.mark_subtask_end(names[1])
    return export_lerobot(tmp / "eps", tmp / "lerobot")


def test_tasks_and_subtasks_are_the_pandas_index(sim_export: Path) -> None:
    from hardware.sim.tasks import get_task

    index, columns = _pandas_index(sim_export / "meta" / "tasks.parquet")
    assert index == ["transfer_cube"] and columns == {"task_index": [0]}
    data = pq.read_table(sim_export / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    # LeRobotDataset.__getitem__: item["task"] = meta.tasks.iloc[task_index].name
    assert {index[i] for i in data["task_index"]} == {"transfer_cube"}
    sub_index, sub_columns = _pandas_index(sim_export / "meta" / "subtasks.parquet")
    assert sub_columns == {"subtask_index": list(range(len(sub_index)))}
    first, second = (s.name for s in get_task("transfer_cube").subtasks()[:2])
    n = SIM_LENGTHS[0]
    assert [sub_index[i] for i in data["subtask_index"][:n]] == [first] * (n // 2 + 1) + [second] * (n - n // 2 - 1)
    assert pq.read_table(sim_export / "meta" / "tasks.parquet").schema.names == ["task_index", "__index_level_0__"]


def test_info_fps_is_an_int_and_videos_are_height_width_channels(sim_export: Path) -> None:
    info = json.loads((sim_export / "meta" / "info.json").read_text())
    assert type(info["fps"]) is int and info["fps"] == 50
    for cam in CAMS:
        feature = info["features"][f"observation.images.{cam}"]
        assert feature["shape"] == [48, 64, 3]
        assert feature["names"] == ["height", "width", "channels"]
        assert type(feature["info"]["video.fps"]) is int and feature["info"]["video.fps"] == 50


def test_stats_json_has_quantiles_for_every_feature(sim_export: Path) -> None:
    info = json.loads((sim_export / "meta" / "info.json").read_text())
    stats = json.loads((sim_export / "meta" / "stats.json").read_text())
    assert set(stats) == set(info["features"])
    total = sum(SIM_LENGTHS)
    for feature, s in stats.items():
        assert set(s) == STAT_KEYS, feature
        shape = (
            (3, 1, 1) if info["features"][feature]["dtype"] == "video" else tuple(info["features"][feature]["shape"])
        )
        for k in STAT_KEYS - {"count"}:
            assert np.array(s[k]).shape == shape, (feature, k)
        qs = np.stack([np.array(s[k], dtype=float) for k in ("min", "q01", "q10", "q50", "q90", "q99", "max")])
        assert np.all(np.diff(qs, axis=0) >= -1e-9), feature
        assert s["count"] == [total], feature  # every frame sampled: each episode is under 100 frames
    data = pq.read_table(sim_export / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    state = np.array(data["observation.state"], dtype=np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], state.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["std"], state.std(0), rtol=1e-4, atol=1e-6)
    assert stats["frame_index"]["min"] == [0] and stats["frame_index"]["max"] == [max(SIM_LENGTHS) - 1]
    assert np.all(np.array(stats["observation.images.cam_high"]["max"]) <= 1.0)


def test_episodes_parquet_has_per_episode_stats_columns(sim_export: Path) -> None:
    info = json.loads((sim_export / "meta" / "info.json").read_text())
    eps = pq.read_table(sim_export / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    stats_columns = {c for c in eps if c.startswith("stats/")}
    assert stats_columns == {f"stats/{f}/{k}" for f in info["features"] for k in STAT_KEYS}
    data = pq.read_table(sim_export / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    action = np.array(data["action"], dtype=np.float64)
    ends = np.cumsum(SIM_LENGTHS)
    for ep, (n, end) in enumerate(zip(SIM_LENGTHS, ends, strict=True)):
        part = action[end - n : end]
        assert eps["stats/action/count"][ep] == [n]
        np.testing.assert_allclose(eps["stats/action/mean"][ep], part.mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(eps["stats/action/min"][ep], part.min(0), rtol=1e-6)
        assert eps["stats/observation.images.cam_left_wrist/count"][ep] == [n]
        assert np.array(eps["stats/observation.images.cam_left_wrist/q50"][ep]).shape == (3, 1, 1)
        assert eps["stats/episode_index/min"][ep] == [ep] and eps["stats/episode_index/max"][ep] == [ep]
    # one frame: every quantile is the mean (LeRobot's rule below two samples)
    assert eps["stats/action/q01"][2] == eps["stats/action/mean"][2] == eps["stats/action/q99"][2]
    # the dataset's quantiles are the count-weighted mean of the episodes' (LeRobot's aggregate_stats)
    stats = json.loads((sim_export / "meta" / "stats.json").read_text())
    w = np.array(SIM_LENGTHS, dtype=float)[:, None]
    expected = (np.array(eps["stats/action/q90"]) * w).sum(0) / w.sum()
    np.testing.assert_allclose(stats["action"]["q90"], expected, rtol=1e-9)
    np.testing.assert_allclose(stats["action"]["min"], action.min(0), rtol=1e-6)


def test_quantiles_and_image_sampling_follow_lerobot() -> None:
    from hardware.lerobot import _downsample, _image_sample_indices, _stats

    x = np.random.default_rng(0).normal(size=(20_000, 2))
    s = _stats(x)
    for k, q in (("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)):
        np.testing.assert_allclose(s[k], np.quantile(x, q, axis=0), atol=0.01)
    assert len(_image_sample_indices(50)) == 50
    assert len(_image_sample_indices(300)) == 100
    assert len(_image_sample_indices(1000)) == 177 and max(_image_sample_indices(1000)) == 999
    assert _downsample(np.zeros((480, 640, 3), np.uint8)).shape == (120, 160, 3)
    assert _downsample(np.zeros((240, 320, 3), np.uint8)).shape == (120, 160, 3)
    assert _downsample(np.zeros((48, 64, 3), np.uint8)).shape == (48, 64, 3)


def test_export_refuses_a_fractional_frame_rate(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    with EpisodeWriter(tmp_path / "eps", task="t", fps=29.97) as w:
        w.add(make_obs(0, rng), make_action(rng))
    with pytest.raises(ValueError, match="whole number of fps"):
        export_lerobot(tmp_path / "eps", tmp_path / "out")


REFERENCE = Path(__file__).parent / "data" / "lerobot_reference"  # LeRobot 0.4.4's own writer, see scripts/


def _types(path: Path) -> dict[str, str]:
    return {f.name: str(f.type).replace("large_string", "string") for f in pq.read_schema(path)}


def test_layout_matches_a_dataset_written_by_lerobot_itself(sim_export: Path) -> None:
    ref_info = json.loads((REFERENCE / "meta" / "info.json").read_text())
    info = json.loads((sim_export / "meta" / "info.json").read_text())
    assert set(info) - set(ref_info) == {"source_format"} and set(ref_info) <= set(info)
    for k, v in ref_info.items():
        assert type(info[k]) is type(v), k
        if k in ("codebase_version", "chunks_size", "data_files_size_in_mb", "video_files_size_in_mb", "fps"):
            assert info[k] == v, k
        if k in ("data_path", "video_path"):
            assert info[k] == v, k
    for name, ref in ref_info["features"].items():
        ours = info["features"][name]
        assert ours["dtype"] == ref["dtype"] and len(ours["shape"]) == len(ref["shape"]), name
        if ref["dtype"] == "video":
            assert ours["shape"] == ref["shape"] and ours["names"] == ref["names"]
            assert set(ours["info"]) == set(ref["info"])
            assert {k: type(v) for k, v in ours["info"].items()} == {k: type(v) for k, v in ref["info"].items()}
        elif ref["names"] is None:
            assert ours["names"] is None and ours["shape"] == ref["shape"], name

    ref_stats = json.loads((REFERENCE / "meta" / "stats.json").read_text())
    stats = json.loads((sim_export / "meta" / "stats.json").read_text())
    for name, ref in ref_stats.items():
        assert list(stats[name]) == list(ref), name
        for k, v in ref.items():
            assert np.array(stats[name][k]).shape == np.array(v).shape, (name, k)

    tasks = pq.read_schema(sim_export / "meta" / "tasks.parquet")
    ref_tasks = pq.read_schema(REFERENCE / "meta" / "tasks.parquet")
    assert _types(sim_export / "meta" / "tasks.parquet") == _types(REFERENCE / "meta" / "tasks.parquet")
    ours_meta, ref_meta = (json.loads(s.metadata[b"pandas"]) for s in (tasks, ref_tasks))
    assert ours_meta["index_columns"] == ref_meta["index_columns"]
    assert [c["field_name"] for c in ours_meta["columns"]] == [c["field_name"] for c in ref_meta["columns"]]

    episodes = "meta/episodes/chunk-000/file-000.parquet"
    ours_ep, ref_ep = _types(sim_export / episodes), _types(REFERENCE / episodes)
    assert {k: ours_ep.get(k) for k in ref_ep} == ref_ep
    order = [k for k in ours_ep if k in ref_ep]
    assert order == list(ref_ep)  # LeRobot's column order, our extra columns aside
    data = "data/chunk-000/file-000.parquet"
    ours_data, ref_data = _types(sim_export / data), _types(REFERENCE / data)
    assert {k: ours_data.get(k) for k in ref_data} == ref_data
    assert [k for k in ours_data if k in ref_data] == list(ref_data)
    assert [k for k in info["features"] if k in ref_info["features"]] == list(ref_info["features"])
