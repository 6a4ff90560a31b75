"""Export a directory of episodes to LeRobot's v3.0 dataset layout (parquet + mp4 + meta/).

Written layout (all episodes in one data file and one video file per camera, which is what
v3.0 does for datasets under its 100 MB / 200 MB file limits)::

    meta/info.json                         codebase_version "v3.0", fps, features, paths, totals
    meta/stats.json                        per-feature mean / std / min / max / count
    meta/tasks.parquet                     task_index, task
    meta/subtasks.parquet                  subtask_index, subtask (our marks)
    meta/episodes/chunk-000/file-000.parquet  one row per episode: length, index ranges, video spans
    data/chunk-000/file-000.parquet        one row per frame
    videos/observation.images.<cam>/chunk-000/file-000.mp4

Frames carry ``observation.state`` (14 joints), ``observation.ee_quat`` (8), ``observation.base_pose``
(3), ``observation.base_vel`` (2), ``action`` (16: joint targets then base (v, omega), the
``Action.vector`` layout), ``timestamp`` (s from the episode's start), ``frame_index``,
``episode_index``, ``index``, ``task_index`` and ``subtask_index`` (-1 after the last mark).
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

from hardware.episodes import EpisodeReader, list_episodes
from hardware.interface import JOINT_NAMES

log = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"

_VECTORS: dict[str, tuple[str, list[str]]] = {
    "observation.state": ("qpos", list(JOINT_NAMES)),
    "observation.ee_quat": (
        "ee_quat",
        [f"{side}_{c}" for side in ("left", "right") for c in ("qw", "qx", "qy", "qz")],
    ),
    "observation.base_pose": ("base_pose", ["x", "y", "theta"]),
    "observation.base_vel": ("base_vel", ["v", "omega"]),
    "action": ("action", [*JOINT_NAMES, "base_v", "base_omega"]),
}


def _vector(r: EpisodeReader, key: str) -> NDArray[np.float32]:
    if key == "action":
        return np.concatenate([r.action, r.base_action], axis=1).astype(np.float32)
    arr: NDArray[np.float64] = getattr(r, _VECTORS[key][0])
    return arr.reshape(len(r), -1).astype(np.float32)


def _stats(x: NDArray[Any]) -> dict[str, Any]:
    return {
        "mean": x.mean(axis=0).tolist(),
        "std": x.std(axis=0).tolist(),
        "min": x.min(axis=0).tolist(),
        "max": x.max(axis=0).tolist(),
        "count": [int(x.shape[0])],
    }


def _list_column(arr: NDArray[np.float32]) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1), type=pa.float32()), arr.shape[1])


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
    fps = float(first.meta["fps"])
    cams = first.cameras
    for r in readers:
        if r.cameras != cams or float(r.meta["fps"]) != fps:
            raise ValueError(
                f"{r.path.name} has cameras {r.cameras} at {r.meta['fps']} fps but {first.path.name} has "
                f"{cams} at {fps} fps; export episodes of one configuration together"
            )
    shapes = {c: first.image(c, 0).shape for c in cams}
    tasks = sorted({str(r.meta["task"]) for r in readers})
    subtasks = sorted({name for r in readers for name, _ in r.marks})
    (out / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (out / "data" / "chunk-000").mkdir(parents=True)

    columns: dict[str, list[Any]] = {k: [] for k in _VECTORS}
    scalars: dict[str, list[NDArray[Any]]] = {
        k: [] for k in ("timestamp", "frame_index", "episode_index", "index", "task_index", "subtask_index")
    }
    episodes: dict[str, list[Any]] = {"episode_index": [], "tasks": [], "length": []}
    offset = 0
    for ep, r in enumerate(readers):
        n = len(r)
        for k in _VECTORS:
            columns[k].append(_vector(r, k))
        sub = np.full(n, -1, dtype=np.int64)
        for name, start, end in r.segments():
            sub[start:end] = subtasks.index(name)
        scalars["timestamp"].append((np.arange(n) / fps).astype(np.float32))
        scalars["frame_index"].append(np.arange(n, dtype=np.int64))
        scalars["episode_index"].append(np.full(n, ep, dtype=np.int64))
        scalars["index"].append(np.arange(offset, offset + n, dtype=np.int64))
        scalars["task_index"].append(np.full(n, tasks.index(str(r.meta["task"])), dtype=np.int64))
        scalars["subtask_index"].append(sub)
        episodes["episode_index"].append(ep)
        episodes["tasks"].append([str(r.meta["task"])])
        episodes["length"].append(n)
        episodes.setdefault("data/chunk_index", []).append(0)
        episodes.setdefault("data/file_index", []).append(0)
        episodes.setdefault("dataset_from_index", []).append(offset)
        episodes.setdefault("dataset_to_index", []).append(offset + n)
        episodes.setdefault("meta/episodes/chunk_index", []).append(0)
        episodes.setdefault("meta/episodes/file_index", []).append(0)
        episodes.setdefault("source_file", []).append(r.path.name)
        episodes.setdefault("subtask_marks", []).append(json.dumps(r.marks))
        offset += n
    total = offset

    table: dict[str, pa.Array] = {k: _list_column(np.concatenate(v)) for k, v in columns.items()}
    for k, v in scalars.items():
        table[k] = pa.array(np.concatenate(v))
    data_file = out / DATA_PATH.format(chunk_index=0, file_index=0)
    pq.write_table(pa.table(table), data_file)

    stats: dict[str, Any] = {k: _stats(np.concatenate(v)) for k, v in columns.items()}
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        stats[k] = _stats(np.concatenate(scalars[k]).reshape(-1, 1))

    for cam in cams:
        key = f"observation.images.{cam}"
        video = out / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
        video.parent.mkdir(parents=True)
        h, w = shapes[cam][:2]
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV could not open an mp4v video writer for {video}")
        pixel_sum = np.zeros(3)
        pixel_sq = np.zeros(3)
        lo, hi = np.full(3, 1.0), np.zeros(3)
        t0 = 0.0
        try:
            for r in readers:
                for img in r.iter_images(cam):
                    writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                    # statistics on every 4th pixel each way: the same per-channel figures at 1/16 the cost
                    x = img[::4, ::4].reshape(-1, 3).astype(np.float32) / 255.0
                    pixel_sum += x.mean(axis=0)
                    pixel_sq += (x * x).mean(axis=0)
                    lo, hi = np.minimum(lo, x.min(axis=0)), np.maximum(hi, x.max(axis=0))
                episodes.setdefault(f"videos/{key}/chunk_index", []).append(0)
                episodes.setdefault(f"videos/{key}/file_index", []).append(0)
                episodes.setdefault(f"videos/{key}/from_timestamp", []).append(t0)
                t0 += len(r) / fps
                episodes.setdefault(f"videos/{key}/to_timestamp", []).append(t0)
        finally:
            writer.release()
        mean = pixel_sum / total
        std = np.sqrt(np.maximum(pixel_sq / total - mean**2, 0.0))
        stats[key] = {
            "mean": [[[float(m)]] for m in mean],
            "std": [[[float(s)]] for s in std],
            "min": [[[float(m)]] for m in lo],
            "max": [[[float(m)]] for m in hi],
            "count": [total],
        }

    pq.write_table(pa.table(episodes), out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    pq.write_table(
        pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks)}),
        out / "meta" / "tasks.parquet",
    )
    pq.write_table(
        pa.table({"subtask_index": pa.array(range(len(subtasks)), pa.int64()), "subtask": pa.array(subtasks)}),
        out / "meta" / "subtasks.parquet",
    )

    features: dict[str, Any] = {}
    for cam in cams:
        h, w = shapes[cam][:2]
        features[f"observation.images.{cam}"] = {
            "dtype": "video",
            "shape": [3, h, w],
            "names": ["channels", "height", "width"],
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
    for k, (_, names) in _VECTORS.items():
        features[k] = {"dtype": "float32", "shape": [len(names)], "names": names}
    features["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in ("frame_index", "episode_index", "index", "task_index", "subtask_index"):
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
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    (out / "meta" / "stats.json").write_text(json.dumps(stats, indent=2))
    log.info("exported %d episodes (%d frames) to %s", len(readers), total, out)
    return out
