"""Export a directory of episodes to LeRobot's v3.0 dataset layout (parquet + mp4 + meta/).

Written layout (all episodes in one data file and one video file per camera, which is what
v3.0 does for datasets under its 100 MB / 200 MB file limits)::

    meta/info.json                         codebase_version "v3.0", fps (int), features, paths, totals
    meta/stats.json                        per feature: min max mean std count q01 q10 q50 q90 q99
    meta/tasks.parquet                     index: task text; column task_index (a pandas index)
    meta/subtasks.parquet                  index: subtask name; column subtask_index (our marks)
    meta/episodes/chunk-000/file-000.parquet  one row per episode: length, index ranges, video spans,
                                           stats/<feature>/<stat> (that episode's statistics)
    data/chunk-000/file-000.parquet        one row per frame
    videos/observation.images.<cam>/chunk-000/file-000.mp4

It follows what LeRobot 0.4.4's own writer produces, so ``LeRobotDataset`` and LeRobot's episode
tools treat the export as one of theirs: ``ds[i]["task"]`` is the task text and
``meta.get_task_index(text)`` finds it (the text is the parquet's pandas index, written here with
pyarrow alone); statistics are computed per episode and ``stats.json`` aggregates them the way
LeRobot does (min/max over episodes, mean and std pooled, each quantile the count-weighted mean of
the episodes' quantiles); quantiles come from a 5000-bin histogram per dimension, linearly
interpolated in the bin. Camera statistics are per channel in [0, 1], shape (3, 1, 1), over frames
sampled evenly across the episode (every frame below 100 frames, then ``n ** 0.75``, at most
10 000), each reduced by a whole factor to about 150 px when its longer side is 300 px or more;
their ``count`` is the number of sampled frames. Video features are ``[H, W, 3]`` named
``height, width, channels``.

Frames carry, sized and named by the episodes' ``RobotSpec`` (RoboMatch's for files without one),
``observation.state`` (the joints: 14 on RoboMatch), ``observation.ee_quat`` (4 per arm),
``observation.base_pose`` (3) and ``observation.base_vel`` (the base command's entries; both only for
a robot with a base), ``action`` (joint targets then the base command, the ``Action.vector`` layout:
16 on RoboMatch), ``timestamp`` (s from the episode's start), ``frame_index``,
``episode_index``, ``index``, ``task_index`` and ``subtask_index`` (-1 after the last mark; LeRobot's
reader looks -1 up as the last row of ``subtasks.parquet``, so such frames read back with a subtask).
Videos are MPEG-4 Part 2 (``mp4v``) written with OpenCV, readable by OpenCV, PyAV and torchcodec.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from hardware.atomic_file import write_text_atomic
from hardware.episodes import EpisodeReader, list_episodes
from hardware.interface import RobotSpec

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)  # q01 q10 q50 q90 q99
HISTOGRAM_BINS = 5000


def _vectors(spec: RobotSpec) -> dict[str, tuple[str, list[str]]]:
    """Each vector feature: the reader attribute it comes from and its entries' names, from ``spec``."""
    joints = list(spec.joint_names)
    out = {
        "observation.state": ("qpos", joints),
        "observation.ee_quat": ("ee_quat", [f"{a.name}_{c}" for a in spec.arms for c in ("qw", "qx", "qy", "qz")]),
    }
    if spec.has_base:
        out["observation.base_pose"] = ("base_pose", ["x", "y", "theta"])
        out["observation.base_vel"] = ("base_vel", list(spec.base_command))
    out["action"] = ("action", [*joints, *(f"base_{c}" for c in spec.base_command)])
    return out


# in LeRobot's order: the dataset's own features first (subtask_index), then the ones every dataset has
_SCALARS = ("subtask_index", "timestamp", "frame_index", "episode_index", "index", "task_index")

Stats = dict[str, NDArray[Any]]


def _vector(r: EpisodeReader, attr: str) -> NDArray[np.float32]:
    if attr == "action":
        return np.concatenate([r.action, r.base_action], axis=1).astype(np.float32)
    arr: NDArray[np.float64] = getattr(r, attr)
    return arr.reshape(len(r), -1).astype(np.float32)


def _quantile(counts: NDArray[np.int64], edges: NDArray[np.float64], target: float) -> float:
    """The value below which ``target`` of the histogram's samples lie, interpolated inside its bin."""
    cum = np.cumsum(counts)
    i = int(np.searchsorted(cum, target))
    if i == 0:
        return float(edges[0])
    if i >= len(cum):
        return float(edges[-1])
    below = cum[i - 1]
    inside = cum[i] - below
    if inside == 0:
        return float(edges[i])
    return float(edges[i] + (target - below) / inside * (edges[i + 1] - edges[i]))


def _stats(x: NDArray[Any]) -> Stats:
    """min, max, mean, std, count and the quantiles of ``x`` (samples, dims), per dimension.

    min and max keep ``x``'s dtype (integers stay integers, as in LeRobot's files); the rest are float64.
    With fewer than two samples every quantile is the mean.
    """
    n = x.shape[0]
    xf = x.astype(np.float64)
    mean = xf.mean(axis=0)
    std = np.sqrt(np.maximum((xf * xf).mean(axis=0) - mean**2, 0.0))
    out: Stats = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": mean, "std": std, "count": np.array([n])}
    if n < 2:
        for k in QUANTILE_KEYS:
            out[k] = mean.copy()
        return out
    lo, hi = xf.min(axis=0), xf.max(axis=0)
    qs = np.empty((len(QUANTILES), x.shape[1]))
    for d in range(x.shape[1]):
        edges = np.linspace(lo[d] - 1e-10, hi[d] + 1e-10, HISTOGRAM_BINS + 1)
        counts, _ = np.histogram(xf[:, d], bins=edges)
        for j, q in enumerate(QUANTILES):
            qs[j, d] = _quantile(counts, edges, q * n)
    for j, k in enumerate(QUANTILE_KEYS):
        out[k] = qs[j]
    return out


def _aggregate(per_episode: list[Stats]) -> Stats:
    """One feature's dataset statistics from its episodes' (LeRobot's ``aggregate_stats`` rule)."""
    counts = np.stack([s["count"] for s in per_episode]).astype(np.float64)  # (episodes, 1)
    total = counts.sum(axis=0)
    means = np.stack([s["mean"] for s in per_episode])
    w = counts.reshape(counts.shape[0], *([1] * (means.ndim - 1)))
    mean = (means * w).sum(axis=0) / total
    var = np.stack([s["std"] ** 2 + (s["mean"] - mean) ** 2 for s in per_episode])
    out: Stats = {
        "min": np.stack([s["min"] for s in per_episode]).min(axis=0),
        "max": np.stack([s["max"] for s in per_episode]).max(axis=0),
        "mean": mean,
        "std": np.sqrt((var * w).sum(axis=0) / total),
        "count": np.array([int(total[0])]),
    }
    for k in QUANTILE_KEYS:
        out[k] = (np.stack([s[k] for s in per_episode]) * w).sum(axis=0) / total
    return out


def _image_sample_indices(n: int) -> set[int]:
    """Which of an episode's ``n`` frames enter its image statistics (LeRobot's sampling)."""
    wanted = n if n < 100 else max(100, min(int(n**0.75), 10_000))
    return {int(i) for i in np.round(np.linspace(0, n - 1, wanted))}


def _downsample(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    h, w = img.shape[:2]
    if max(h, w) < 300:
        return img
    f = int(max(h, w) / 150)
    return img[::f, ::f]


def _image_stats(frames: list[NDArray[np.uint8]]) -> Stats:
    """Per-channel statistics in [0, 1], shape (3, 1, 1); ``count`` is the number of frames."""
    s = _stats(np.stack(frames).reshape(-1, 3))
    return {
        k: np.array([len(frames)]) if k == "count" else (v.astype(np.float64) / 255.0).reshape(3, 1, 1)
        for k, v in s.items()
    }


def _list_column(arr: NDArray[np.float32]) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1), type=pa.float32()), arr.shape[1])


def _write_indexed(names: list[str], column: str, path: Path) -> None:
    """Write ``names`` as a pandas string index with one int64 column ``column`` (0, 1, ...).

    This is the file ``pandas.DataFrame({column: range(n)}, index=names).to_parquet(path)`` writes,
    made with pyarrow alone: pandas (and so LeRobot) reads the names back as the index.
    """
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {"name": column, "field_name": column, "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    schema = pa.schema(
        [pa.field(column, pa.int64()), pa.field("__index_level_0__", pa.string())],
        metadata={b"pandas": json.dumps(pandas_meta).encode()},
    )
    table = pa.table([pa.array(range(len(names)), pa.int64()), pa.array(names, pa.string())], schema=schema)
    pq.write_table(table, path)


def export_lerobot(
    episodes_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str], robot_type: str = "robomatch"
) -> Path:
    """Write every complete episode in ``episodes_dir`` as one LeRobot v3.0 dataset in ``out_dir``."""
    paths = list_episodes(episodes_dir)
    if not paths:
        raise FileNotFoundError(f"no complete episodes (episode_NNNNNN.hdf5) in {episodes_dir}")
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} is not empty; export into a new directory")
    readers = [EpisodeReader(p) for p in paths]
    try:
        return _export(readers, out, robot_type)
    finally:
        for r in readers:
            r.close()


def _export(readers: list[EpisodeReader], out: Path, robot_type: str) -> Path:
    first = readers[0]
    fps_f = float(first.meta["fps"])
    if fps_f != round(fps_f) or fps_f < 1:
        raise ValueError(f"{first.path.name} was recorded at {fps_f} fps; LeRobot needs a whole number of fps")
    fps = round(fps_f)
    cams = first.cameras
    for r in readers:
        if r.cameras != cams or float(r.meta["fps"]) != fps_f:
            raise ValueError(
                f"{r.path.name} has cameras {r.cameras} at {r.meta['fps']} fps but {first.path.name} has "
                f"{cams} at {fps_f} fps; export episodes of one configuration together"
            )
    layout = first.layout
    for r in readers:
        if (r.layout.joint_names, r.layout.arms, r.layout.base_command) != (
            layout.joint_names,
            layout.arms,
            layout.base_command,
        ):
            raise ValueError(
                f"{r.path.name} was recorded on a robot with joints {r.layout.joint_names} and base "
                f"{r.layout.base_command}, {first.path.name} on one with {layout.joint_names} and base "
                f"{layout.base_command}; export episodes of one robot together"
            )
    vectors = _vectors(layout)
    shapes = {c: first.image(c, 0).shape for c in cams}
    tasks = sorted({str(r.meta["task"]) for r in readers})
    subtasks = sorted({name for r in readers for name, _ in r.marks})
    (out / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (out / "data" / "chunk-000").mkdir(parents=True)

    columns: dict[str, list[NDArray[np.float32]]] = {k: [] for k in vectors}
    scalars: dict[str, list[NDArray[Any]]] = {k: [] for k in _SCALARS}
    ep_stats: list[dict[str, Stats]] = []
    offset = 0
    for ep, r in enumerate(readers):
        n = len(r)
        stats_ep: dict[str, Stats] = {}
        for k, (attr, _) in vectors.items():
            v = _vector(r, attr)
            columns[k].append(v)
            stats_ep[k] = _stats(v)
        sub = np.full(n, -1, dtype=np.int64)
        for name, start, end in r.segments():
            sub[start:end] = subtasks.index(name)
        ep_scalars: dict[str, NDArray[Any]] = {
            "timestamp": (np.arange(n) / fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, ep, dtype=np.int64),
            "index": np.arange(offset, offset + n, dtype=np.int64),
            "task_index": np.full(n, tasks.index(str(r.meta["task"])), dtype=np.int64),
            "subtask_index": sub,
        }
        for k, col in ep_scalars.items():
            scalars[k].append(col)
            stats_ep[k] = _stats(col.reshape(-1, 1))
        ep_stats.append(stats_ep)
        offset += n
    total = offset

    table: dict[str, pa.Array] = {k: _list_column(np.concatenate(v)) for k, v in columns.items()}
    for k, parts in scalars.items():
        table[k] = pa.array(np.concatenate(parts))
    pq.write_table(pa.table(table), out / DATA_PATH.format(chunk_index=0, file_index=0))

    spans: dict[str, list[tuple[float, float]]] = {}
    for cam in cams:
        key = f"observation.images.{cam}"
        video = out / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
        video.parent.mkdir(parents=True)
        h, w = shapes[cam][:2]
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"mp4v"), float(fps), (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV could not open an mp4v video writer for {video}")
        spans[key] = []
        t0 = 0.0
        try:
            for ep, r in enumerate(readers):
                keep = _image_sample_indices(len(r))
                sampled = []
                for i, img in enumerate(r.iter_images(cam)):
                    writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                    if i in keep:
                        sampled.append(_downsample(img))
                ep_stats[ep][key] = _image_stats(sampled)
                spans[key].append((t0, t0 + len(r) / fps))
                t0 += len(r) / fps
        finally:
            writer.release()

    # one row per episode, columns in the order LeRobot's writer gives them
    episodes: dict[str, list[Any]] = {
        "episode_index": list(range(len(readers))),
        "tasks": [[str(r.meta["task"])] for r in readers],
        "length": [len(r) for r in readers],
        "data/chunk_index": [0] * len(readers),
        "data/file_index": [0] * len(readers),
        "dataset_from_index": [int(s[0]) for s in scalars["index"]],
        "dataset_to_index": [int(s[-1]) + 1 for s in scalars["index"]],
    }
    for key, sp in spans.items():
        episodes[f"videos/{key}/chunk_index"] = [0] * len(readers)
        episodes[f"videos/{key}/file_index"] = [0] * len(readers)
        episodes[f"videos/{key}/from_timestamp"] = [a for a, _ in sp]
        episodes[f"videos/{key}/to_timestamp"] = [b for _, b in sp]
    order = [f"observation.images.{cam}" for cam in cams] + [*vectors, *_SCALARS]
    for feature in order:  # info.json's feature order, as LeRobot's writer gives it
        for stat in ep_stats[0][feature]:
            episodes[f"stats/{feature}/{stat}"] = [s[feature][stat].tolist() for s in ep_stats]
    episodes["meta/episodes/chunk_index"] = [0] * len(readers)
    episodes["meta/episodes/file_index"] = [0] * len(readers)
    episodes["source_file"] = [r.path.name for r in readers]
    episodes["subtask_marks"] = [json.dumps(r.marks) for r in readers]
    pq.write_table(pa.table(episodes), out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    _write_indexed(tasks, "task_index", out / "meta" / "tasks.parquet")
    _write_indexed(subtasks, "subtask_index", out / "meta" / "subtasks.parquet")

    stats = {f: {k: v.tolist() for k, v in _aggregate([s[f] for s in ep_stats]).items()} for f in order}

    features: dict[str, Any] = {}
    for cam in cams:
        h, w = shapes[cam][:2]
        features[f"observation.images.{cam}"] = {
            "dtype": "video",
            "shape": [h, w, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.height": h,
                "video.width": w,
                "video.codec": "mpeg4",
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "video.fps": fps,
                "video.channels": 3,
                "has_audio": False,
            },
        }
    for k, (_, names) in vectors.items():
        features[k] = {"dtype": "float32", "shape": [len(names)], "names": names}
    features["subtask_index"] = {"dtype": "int64", "shape": [1], "names": None}
    features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ("frame_index", "episode_index", "index", "task_index"):
        features[k] = {"dtype": "int64", "shape": [1], "names": None}
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(readers),
        "total_frames": total,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(readers)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if cams else None,
        "features": features,
        "source_format": {"name": "robomatch-episode", "version": int(first.meta["version"])},
    }
    write_text_atomic(out / "meta" / "info.json", json.dumps(info, indent=4))
    write_text_atomic(out / "meta" / "stats.json", json.dumps(stats, indent=4))
    log.info("exported %d episodes (%d frames) to %s", len(readers), total, out)
    return out
