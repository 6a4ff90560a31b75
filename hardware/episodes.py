"""Episode files: one demonstration per HDF5 file in the ALOHA layout, written crash-safely.

Layout (``format_version`` 2; version 1 files, which lack ``step_source``, read as all demonstration;
sizes from the robot's ``RobotSpec``, stored in the ``spec`` attribute, RoboMatch's when it is null:
J joints (14), A arms (2), B base-command entries (2))::

    /observations/qpos, qvel, effort   (T, J) float64
    /observations/ee_quat               (T, A, 4) w-first
    /observations/ee_gyro               (T, A, 3)
    /observations/base_vel              (T, B)  measured (v, omega)
    /observations/base_pose             (T, 3)  odometry (x, y, theta)
    /observations/images/<cam>          (T, H, W, 3) uint8, one chunk per frame, or, compressed,
                                        (T, L) uint8 JPEG bytes zero-padded to L, with
    /compress_len                       (n_cams, T) the JPEG byte counts (the ALOHA convention)
    /action                             (T, J) joint targets (gripper normalised)
    /base_action                        (T, B)  commanded (v, omega)
    /timestamps                         (T,) observation times (s)
    /subtask_marks/names, /end_step     the operator's / expert's subtask ends (inclusive step)
    /step_source                        (T,) uint8 who chose each action: 0 demonstration,
                                        1 policy, 2 correction (an expert or operator taking over
                                        from a policy: the data aggregation rounds record these)
    /sim/object_poses/<name>            (T, 7) simulation only, optional: each object's position
                                        then w-first quaternion (privileged state: training-time
                                        targets such as an auxiliary "where is the cube" loss,
                                        never a policy input)
    root attrs: sim, compress (bool, as ALOHA), image_codec, format, format_version, task,
                instruction, fps, spec (JSON), n_steps, mean_rate_hz, low_rate, complete

Why this buffering: the small arrays (a few hundred bytes a step) stay in memory and are written
once at ``close``; camera frames (2.7 MB a step for three 480x640 cameras, ~8 GB for a
3000-step episode) are streamed into pre-grown chunked datasets as they arrive, so memory stays
flat and each step costs one memcpy per camera (or one JPEG encode), well inside 20 ms.

Crash safety: everything is written into ``.episode_NNNNNN.hdf5.tmp`` in the target directory;
``close`` writes the small arrays, sets ``complete``, flushes, fsyncs and only then renames to
``episode_NNNNNN.hdf5``. A recorder killed at any point leaves finished episodes untouched and
at most one temporary file, which ``list_episodes`` ignores and ``EpisodeReader`` refuses.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import cv2
import h5py
import numpy as np
from numpy.typing import NDArray

from hardware.interface import QUAT_SIZE, ROBOMATCH, Action, FloatArray, Observation, RobotSpec

log = logging.getLogger(__name__)

FORMAT_NAME = "robomatch-episode"
FORMAT_VERSION = 2
STEP_SOURCES = ("demo", "policy", "correction")
"""Who chose a step's action; stored as the index into this tuple."""
LOW_RATE_HZ = 42.0
"""ALOHA re-records an episode whose mean rate fell below this."""

_EPISODE_RE = re.compile(r"^episode_(\d{6,})\.hdf5$")
_ANY_INDEX_RE = re.compile(r"^\.?episode_(\d{6,})\.hdf5")
_GROW = 256
"""Image datasets grow by this many frames at a time (resizing every step would cost more)."""

Compress = Literal["none", "jpeg"]


class EpisodeFormatError(ValueError):
    """A file that is not a complete, readable episode of a supported format version."""


def episode_path(directory: str | os.PathLike[str], index: int) -> Path:
    """Where episode ``index`` lives once complete."""
    return Path(directory) / f"episode_{index:06d}.hdf5"


def _tmp_path(directory: Path, index: int) -> Path:
    """Where episode ``index`` is written while it is recorded (hidden, never listed)."""
    return directory / f".{episode_path(directory, index).name}.tmp"


_INTERRUPTS = {signal.SIGINT, signal.SIGTERM}


def _defer_interrupts() -> set[int | signal.Signals] | None:
    """Hold SIGINT and SIGTERM back from this thread (the previous mask, to restore); None where
    signal masks do not exist."""
    if not hasattr(signal, "pthread_sigmask"):
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, _INTERRUPTS)


def _restore_interrupts(previous: set[int | signal.Signals] | None) -> None:
    """Deliver what ``_defer_interrupts`` held back (a Python handler runs at the next bytecode)."""
    if previous is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def list_episodes(directory: str | os.PathLike[str]) -> list[Path]:
    """Complete episode files in ``directory``, sorted by index (temporary/partial files skipped)."""
    root = Path(directory)
    if not root.is_dir():
        return []
    found = []
    for p in root.iterdir():
        m = _EPISODE_RE.match(p.name)
        if m and p.is_file():
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def next_index(directory: str | os.PathLike[str]) -> int:
    """One past the highest index used by any episode file, finished, partial or temporary."""
    root = Path(directory)
    used = [int(m.group(1)) for p in root.iterdir() if (m := _ANY_INDEX_RE.match(p.name))] if root.is_dir() else []
    return max(used, default=-1) + 1


def spec_from_dict(d: dict[str, Any]) -> RobotSpec:
    """Rebuild a ``RobotSpec`` from ``RobotSpec.to_dict()`` output (older files: the RoboMatch layout)."""
    return RobotSpec.from_dict(d)


def mean_rate(timestamps: NDArray[np.float64]) -> float:
    """Mean step rate (Hz) over an episode; inf for fewer than two steps or zero duration."""
    if len(timestamps) < 2:
        return float("inf")
    span = float(timestamps[-1] - timestamps[0])
    return float("inf") if span <= 0 else (len(timestamps) - 1) / span


def encode_jpeg(image: NDArray[np.uint8], quality: int = 90) -> NDArray[np.uint8]:
    """RGB uint8 image -> JPEG bytes (as a uint8 array)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {image.shape}")
    return np.asarray(buf, dtype=np.uint8).reshape(-1)


def decode_jpeg(data: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """JPEG bytes -> RGB uint8 image."""
    img = cv2.imdecode(np.asarray(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise EpisodeFormatError("a JPEG frame in the episode could not be decoded")
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)


class _ImageStream:
    """One camera's frames streamed into a growable dataset of the open temp file."""

    def __init__(self, group: h5py.Group, name: str, shape: tuple[int, ...], compress: Compress, quality: int):
        self.shape = shape
        self.compress = compress
        self.quality = quality
        self.n = 0
        self.lengths: list[int] = []
        if compress == "jpeg":
            width = max(4096, int(np.prod(shape) // 4))
            self.ds = group.create_dataset(
                name, shape=(_GROW, width), maxshape=(None, None), dtype=np.uint8, chunks=(1, 4096)
            )
        else:
            self.ds = group.create_dataset(
                name, shape=(_GROW, *shape), maxshape=(None, *shape), dtype=np.uint8, chunks=(1, *shape)
            )

    def append(self, image: NDArray[np.uint8], encoded: NDArray[np.uint8] | None = None) -> None:
        """Store one frame (``encoded``: its JPEG bytes, when already encoded elsewhere)."""
        if self.n >= self.ds.shape[0]:
            self.ds.resize(self.ds.shape[0] + _GROW, axis=0)
        if self.compress == "jpeg":
            data = encode_jpeg(image, self.quality) if encoded is None else encoded
            if data.size > self.ds.shape[1]:
                self.ds.resize(int(data.size * 1.25), axis=1)
            # only the bytes are written: the zero padding after them is never allocated on disk
            self.ds[self.n, : data.size] = data
            self.lengths.append(int(data.size))
        else:
            # one frame is exactly one chunk: hand it to HDF5 as is (no selection, no conversion; ~2x faster)
            frame = np.ascontiguousarray(image, dtype=np.uint8)
            self.ds.id.write_direct_chunk((self.n, 0, 0, 0), frame.data)
        self.n += 1

    def truncate(self, steps: int) -> None:
        """Forget frames past ``steps`` (a step interrupted half way through its cameras)."""
        self.n = min(self.n, steps)
        del self.lengths[steps:]

    def finish(self) -> None:
        self.ds.resize(self.n, axis=0)
        if self.compress == "jpeg" and self.lengths:
            self.ds.resize(max(self.lengths), axis=1)


class EpisodeWriter:
    """Records one episode step by step; ``close()`` makes it a finished file atomically.

    As a context manager a clean exit closes; an exception keeps what was recorded as
    ``episode_NNNNNN.hdf5.partial`` (marked incomplete, never listed or read as whole).
    """

    def __init__(
        self,
        directory: str | os.PathLike[str],
        task: str,
        instruction: str = "",
        fps: float = 50.0,
        spec: RobotSpec | None = None,
        cameras: tuple[str, ...] | None = None,
        compress: Compress = "none",
        index: int | None = None,
        jpeg_quality: int = 90,
        sim: bool | None = None,
        durable: bool = True,
        encode_threads: int | None = None,
    ) -> None:
        if compress not in ("none", "jpeg"):
            raise ValueError(f"compress must be 'none' or 'jpeg', got {compress!r}")
        if fps <= 0:
            raise ValueError(f"fps must be positive, got {fps}")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.task = task
        self.instruction = instruction
        self.fps = float(fps)
        self.spec = spec
        self._layout = spec if spec is not None else ROBOMATCH
        """The shapes every step is checked against."""
        self.compress: Compress = compress
        self.jpeg_quality = int(jpeg_quality)
        self.sim = sim
        self.durable = durable
        self._cameras = cameras
        self._streams: dict[str, _ImageStream] = {}
        self._low: dict[str, list[FloatArray]] = {
            k: []
            for k in (
                "qpos",
                "qvel",
                "effort",
                "ee_quat",
                "ee_gyro",
                "base_vel",
                "base_pose",
                "action",
                "base_action",
            )
        }
        self._t: list[float] = []
        self._source: list[int] = []
        self._poses: dict[str, list[FloatArray]] = {}
        self._marks: list[tuple[str, int]] = []
        self._closed = False
        workers = min(len(cameras) if cameras else 3, os.cpu_count() or 1) if encode_threads is None else encode_threads
        self._pool = (
            ThreadPoolExecutor(workers, thread_name_prefix="jpeg") if compress == "jpeg" and workers > 1 else None
        )
        # the temporary file is claimed last, and removed again if anything (Ctrl-C included) stops
        # the constructor after it: no caller holds a writer yet that could keep or discard it.
        # SIGINT/SIGTERM wait while the file is created (an interrupt inside h5py's constructor
        # would leave a file no one knows of) and arrive inside the clean-up below.
        deferred = _defer_interrupts()
        try:
            claimed, handle = self._claim(index)
        except BaseException:
            _restore_interrupts(deferred)
            self._shutdown_pool()
            raise
        try:
            _restore_interrupts(deferred)
            self.index = claimed
            self.path = episode_path(self.directory, claimed)
            self.tmp_path = _tmp_path(self.directory, claimed)
            self._file: h5py.File | None = handle
            handle.attrs["complete"] = False
        except BaseException:
            handle.close()
            _tmp_path(self.directory, claimed).unlink(missing_ok=True)
            self._shutdown_pool()
            raise

    def _claim(self, index: int | None) -> tuple[int, h5py.File]:
        """Create this episode's temporary file exclusively, so two recorders never share an index."""
        auto = index is None
        i = next_index(self.directory) if index is None else int(index)
        for _ in range(1000):
            final = episode_path(self.directory, i)
            if final.exists() or final.with_name(final.name + ".partial").exists():
                if not auto:
                    raise FileExistsError(f"episode {final} already exists; pass another index or index=None")
            else:
                try:
                    return i, h5py.File(_tmp_path(self.directory, i), "x")
                except (FileExistsError, OSError) as exc:
                    if not auto:
                        raise FileExistsError(f"episode {i} is being recorded by another writer ({exc})") from exc
            i += 1
        raise FileExistsError(f"no free episode index found in {self.directory}")

    def __len__(self) -> int:
        return len(self._t)

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(self._streams) if self._t else (self._cameras or ())

    def _open(self) -> h5py.File:
        if self._file is None or self._closed:
            raise RuntimeError(f"episode writer for {self.path} is closed")
        return self._file

    def _start_images(self, obs: Observation) -> None:
        f = self._open()
        if self._cameras is None:
            if self.spec is not None:
                names = tuple(c for c in self.spec.camera_names if c in obs.images)
            else:
                names = tuple(sorted(obs.images))
        else:
            names = self._cameras
        group = f.create_group("observations/images")
        for cam in names:
            if cam not in obs.images:
                raise KeyError(f"camera {cam!r} is not in the observation (it has {sorted(obs.images)})")
            img = np.asarray(obs.images[cam])
            if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(f"camera {cam!r} must give HxWx3 uint8 images, got {img.dtype} {img.shape}")
            self._streams[cam] = _ImageStream(group, cam, img.shape, self.compress, self.jpeg_quality)

    def add(self, obs: Observation, action: Action, source: str = "demo") -> None:
        """Record one step: the observation, the action taken from it and who chose it
        (``STEP_SOURCES``: a demonstration, a policy, or a correction taking over from one)."""
        self._open()
        if source not in STEP_SOURCES:
            raise ValueError(f"step source must be one of {STEP_SOURCES}, got {source!r}")
        if not self._t:
            self._start_images(obs)
            if self.sim is None:
                self.sim = obs.sim is not None
        imgs = []
        for cam, stream in self._streams.items():
            img = obs.images.get(cam)
            if img is None:
                raise KeyError(f"step {len(self._t)}: camera {cam!r} is missing from the observation")
            if img.shape != stream.shape:
                raise ValueError(f"step {len(self._t)}: camera {cam!r} gave {img.shape}, earlier {stream.shape}")
            imgs.append(img)
        if self._pool is not None:
            # the cameras' JPEG encodes run side by side (OpenCV releases the GIL while encoding)
            encoded = list(self._pool.map(lambda im: encode_jpeg(im, self.jpeg_quality), imgs))
            for stream, img, enc in zip(self._streams.values(), imgs, encoded, strict=True):
                stream.append(img, enc)
        else:
            for stream, img in zip(self._streams.values(), imgs, strict=True):
                stream.append(img)
        low = self._low
        n, arms, b = self._layout.n_joints, self._layout.n_arms, self._layout.base_dim
        low["qpos"].append(np.asarray(obs.qpos, dtype=np.float64).reshape(n))
        low["qvel"].append(np.asarray(obs.qvel, dtype=np.float64).reshape(n))
        low["effort"].append(np.asarray(obs.effort, dtype=np.float64).reshape(n))
        low["ee_quat"].append(np.asarray(obs.ee_quat, dtype=np.float64).reshape(arms, QUAT_SIZE))
        low["ee_gyro"].append(np.asarray(obs.ee_gyro, dtype=np.float64).reshape(arms, 3))
        low["base_vel"].append(np.asarray(obs.base_vel, dtype=np.float64).reshape(b))
        low["base_pose"].append(np.asarray(obs.base_pose, dtype=np.float64).reshape(3))
        low["action"].append(np.asarray(action.qpos, dtype=np.float64).reshape(n))
        low["base_action"].append(np.asarray(action.base_vel, dtype=np.float64).reshape(b))
        self._source.append(STEP_SOURCES.index(source))
        self._add_poses(obs)
        # the step counts only from here: an interrupt (Ctrl-C) anywhere above leaves a half-added
        # step that _drop_unfinished_step trims away before the file is written
        self._t.append(float(obs.t))

    def _drop_unfinished_step(self) -> None:
        """Trim every per-step record to the steps whose ``add`` finished."""
        steps = len(self._t)
        per_step: list[list[Any]] = [*self._low.values(), self._source, *self._poses.values()]
        for rows in per_step:
            del rows[steps:]
        for stream in self._streams.values():
            stream.truncate(steps)

    def _add_poses(self, obs: Observation) -> None:
        """The simulator's object poses, kept only while every step so far has had the same objects."""
        poses = obs.sim.object_poses if obs.sim is not None else {}
        if not self._t:
            self._poses = {k: [] for k in poses}
        elif set(poses) != set(self._poses):
            if self._poses:
                log.warning("step %d: object set changed; this episode records no object poses", len(self._t))
            self._poses = {}
            return
        for name, arr in self._poses.items():
            arr.append(np.asarray(poses[name], dtype=np.float64).reshape(7))

    def mark_subtask_end(self, name: str) -> None:
        """Mark the last added step as the end (inclusive) of subtask ``name``."""
        self._open()
        if not self._t:
            raise ValueError(f"cannot mark subtask {name!r} before any step was added")
        step = len(self._t) - 1
        if self._marks and step <= self._marks[-1][1]:
            prev, at = self._marks[-1]
            raise ValueError(f"subtask {name!r} would be empty: {prev!r} already ends at step {at}; add steps first")
        self._marks.append((str(name), step))

    @property
    def marks(self) -> list[tuple[str, int]]:
        return list(self._marks)

    def _write_small(self, f: h5py.File, complete: bool) -> float:
        self._drop_unfinished_step()
        obs = f.require_group("observations")
        for key in ("qpos", "qvel", "effort", "ee_quat", "ee_gyro", "base_vel", "base_pose"):
            obs.create_dataset(key, data=np.asarray(self._low[key]))
        steps = len(self._t)
        f.create_dataset("action", data=np.asarray(self._low["action"]).reshape(steps, self._layout.n_joints))
        f.create_dataset("base_action", data=np.asarray(self._low["base_action"]).reshape(steps, self._layout.base_dim))
        ts = np.asarray(self._t, dtype=np.float64)
        f.create_dataset("timestamps", data=ts)
        f.create_dataset("step_source", data=np.asarray(self._source, dtype=np.uint8))
        if self._poses and len(self._t):
            group = f.create_group("sim/object_poses")
            for name, arr in self._poses.items():
                group.create_dataset(name, data=np.asarray(arr).reshape(-1, 7))
        for stream in self._streams.values():
            stream.finish()
        if self.compress == "jpeg":
            lens = np.asarray([s.lengths for s in self._streams.values()], dtype=np.int64).reshape(-1, len(ts))
            f.create_dataset("compress_len", data=lens)
        marks = f.create_group("subtask_marks")
        marks.create_dataset("names", data=[m[0] for m in self._marks], dtype=h5py.string_dtype())
        marks.create_dataset("end_step", data=np.asarray([m[1] for m in self._marks], dtype=np.int64))
        rate = mean_rate(ts)
        a = f.attrs
        a["format"] = FORMAT_NAME
        a["format_version"] = FORMAT_VERSION
        a["sim"] = bool(self.sim)
        a["compress"] = self.compress == "jpeg"
        a["image_codec"] = self.compress
        a["cameras"] = json.dumps(list(self._streams))
        a["task"] = self.task
        a["instruction"] = self.instruction
        a["fps"] = self.fps
        a["spec"] = json.dumps(self.spec.to_dict() if self.spec is not None else None)
        a["n_steps"] = len(ts)
        a["mean_rate_hz"] = rate
        a["low_rate"] = bool(rate < LOW_RATE_HZ)
        a["complete"] = complete
        return rate

    def _shutdown_pool(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _finish_file(self, complete: bool) -> float:
        self._shutdown_pool()
        f = self._open()
        try:
            rate = self._write_small(f, complete)
            f.flush()
        finally:
            f.close()
            self._file = None
            self._closed = True
        if self.durable:
            fd = os.open(self.tmp_path, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        return rate

    def _fsync_dir(self) -> None:
        if self.durable:
            fd = os.open(self.directory, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)

    def close(self) -> Path:
        """Finish the episode: write, flush, fsync, rename to ``episode_NNNNNN.hdf5``; returns that path."""
        if self._closed:
            if self.path.exists():
                return self.path
            raise RuntimeError(f"episode writer for {self.path} was already closed without finishing")
        if not self._t:
            self.discard()
            raise ValueError(f"episode {self.path.name} has no steps; nothing was written")
        rate = self._finish_file(complete=True)
        if self.path.exists():
            raise FileExistsError(f"{self.path} appeared while recording; the episode is left at {self.tmp_path}")
        os.replace(self.tmp_path, self.path)
        self._fsync_dir()
        if rate < LOW_RATE_HZ:
            log.warning(
                "episode %s: mean rate %.1f Hz is below %.0f Hz (flagged low_rate)", self.path, rate, LOW_RATE_HZ
            )
        log.info("wrote %s (%d steps, %d marks)", self.path, len(self._t), len(self._marks))
        return self.path

    def discard(self) -> None:
        """Drop the episode being recorded (its temporary file is removed)."""
        self._shutdown_pool()
        if self._file is not None:
            self._file.close()
            self._file = None
        self._closed = True
        self.tmp_path.unlink(missing_ok=True)

    def keep_partial(self) -> Path | None:
        """Keep what was recorded as ``episode_NNNNNN.hdf5.partial`` (marked incomplete)."""
        if self._closed:
            return None
        if not self._t:
            self.discard()
            return None
        self._finish_file(complete=False)
        partial = self.path.with_name(self.path.name + ".partial")
        os.replace(self.tmp_path, partial)
        self._fsync_dir()
        log.warning("kept the interrupted episode as %s (%d steps)", partial, len(self._t))
        return partial

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            try:
                self.keep_partial()
            except Exception:  # the original exception matters more than this one
                log.exception("could not keep the partial episode %s", self.tmp_path)
                self.discard()


class EpisodeReader:
    """Reads a finished episode; small arrays are loaded, images are read on demand."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            self._file = h5py.File(self.path, "r")
        except FileNotFoundError:
            raise
        except OSError as exc:
            raise EpisodeFormatError(
                f"{self.path} is not a readable HDF5 episode (a recorder killed mid-episode leaves such a file): {exc}"
            ) from exc
        try:
            self._load()
        except EpisodeFormatError:
            self._file.close()
            raise
        except (KeyError, ValueError, OSError) as exc:
            self._file.close()
            raise EpisodeFormatError(f"{self.path} is missing episode data: {exc}") from exc

    def _load(self) -> None:
        f = self._file
        a = f.attrs
        if a.get("format") != FORMAT_NAME:
            raise EpisodeFormatError(f"{self.path} is not a {FORMAT_NAME} file (format={a.get('format')!r})")
        version = int(a["format_version"])
        if version > FORMAT_VERSION:
            raise EpisodeFormatError(
                f"{self.path} has format_version {version}; this library reads up to {FORMAT_VERSION}: upgrade it"
            )
        if not bool(a.get("complete", False)):
            raise EpisodeFormatError(f"{self.path} is an incomplete (interrupted) episode, not a whole one")
        o = f["observations"]
        self.qpos: FloatArray = o["qpos"][()]
        self.qvel: FloatArray = o["qvel"][()]
        self.effort: FloatArray = o["effort"][()]
        self.ee_quat: FloatArray = o["ee_quat"][()]
        self.ee_gyro: FloatArray = o["ee_gyro"][()]
        self.base_vel: FloatArray = o["base_vel"][()]
        self.base_pose: FloatArray = o["base_pose"][()]
        self.action: FloatArray = f["action"][()]
        self.base_action: FloatArray = f["base_action"][()]
        self.timestamps: FloatArray = f["timestamps"][()]
        self.step_source: NDArray[np.uint8] = (
            f["step_source"][()].astype(np.uint8)
            if "step_source" in f
            else np.zeros(len(self.timestamps), dtype=np.uint8)
        )
        """Per step, the index into ``STEP_SOURCES`` of who chose the action."""
        poses = f.get("sim/object_poses")
        self.object_poses: dict[str, FloatArray] = {k: poses[k][()] for k in poses} if poses is not None else {}
        """Simulation only (else empty): object name -> (T, 7) position then w-first quaternion."""
        self.cameras: tuple[str, ...] = tuple(json.loads(a["cameras"]))
        self.compressed = bool(a["compress"])
        self._compress_len: NDArray[np.int64] | None = f["compress_len"][()] if self.compressed else None
        names = [n.decode() if isinstance(n, bytes) else str(n) for n in f["subtask_marks/names"][()]]
        ends = [int(e) for e in f["subtask_marks/end_step"][()]]
        self.marks: list[tuple[str, int]] = list(zip(names, ends, strict=True))
        spec_json = json.loads(a["spec"])
        spec = spec_from_dict(spec_json) if spec_json is not None else None
        self.layout: RobotSpec = spec if spec is not None else ROBOMATCH
        """The recorded robot's layout (RoboMatch's for a file without a spec)."""
        rate = float(a["mean_rate_hz"])
        self.meta: dict[str, Any] = {
            "task": str(a["task"]),
            "instruction": str(a["instruction"]),
            "fps": float(a["fps"]),
            "spec": spec,
            "version": version,
            "sim": bool(a["sim"]),
            "compress": str(a["image_codec"]),
            "mean_rate_hz": rate,
            "low_rate": bool(a["low_rate"]),
        }
        n = len(self.timestamps)
        if (
            int(a["n_steps"]) != n
            or self.qpos.shape != (n, self.layout.n_joints)
            or self.action.shape != (n, self.layout.n_joints)
            or self.base_action.shape != (n, self.layout.base_dim)
            or self.step_source.shape != (n,)
            or any(v.shape != (n, 7) for v in self.object_poses.values())
        ):
            raise EpisodeFormatError(
                f"{self.path} has inconsistent arrays: n_steps={int(a['n_steps'])}, qpos {self.qpos.shape}, action "
                f"{self.action.shape}, base_action {self.base_action.shape}; its robot has {self.layout.n_joints} "
                f"joints and {self.layout.base_dim} base entries"
            )

    def __len__(self) -> int:
        return len(self.timestamps)

    def _camera(self, cam: str) -> h5py.Dataset:
        if cam not in self.cameras:
            raise KeyError(f"episode {self.path.name} has no camera {cam!r}; it has {list(self.cameras)}")
        ds: h5py.Dataset = self._file[f"observations/images/{cam}"]
        return ds

    def image(self, cam: str, i: int) -> NDArray[np.uint8]:
        """Frame ``i`` of camera ``cam`` as HxWx3 RGB uint8."""
        ds = self._camera(cam)
        if not -len(self) <= i < len(self):
            raise IndexError(f"step {i} is outside the episode's {len(self)} steps")
        i = i % len(self)
        if self._compress_len is not None:
            n = int(self._compress_len[self.cameras.index(cam), i])
            return decode_jpeg(ds[i, :n])
        return np.asarray(ds[i], dtype=np.uint8)

    def images(self, cam: str) -> NDArray[np.uint8]:
        """All frames of camera ``cam``: (T, H, W, 3) uint8."""
        ds = self._camera(cam)
        if self._compress_len is None:
            return np.asarray(ds[()], dtype=np.uint8)
        return np.stack([self.image(cam, i) for i in range(len(self))])

    def iter_images(self, cam: str) -> Iterator[NDArray[np.uint8]]:
        """Frames one at a time (for long episodes that do not fit in memory at once)."""
        for i in range(len(self)):
            yield self.image(cam, i)

    def observation(self, i: int, cameras: tuple[str, ...] | None = None) -> Observation:
        """Step ``i`` as the ``Observation`` the recorder saw (images of ``cameras``, default all)."""
        cams = self.cameras if cameras is None else cameras
        return Observation(
            t=float(self.timestamps[i]),
            qpos=self.qpos[i].copy(),
            qvel=self.qvel[i].copy(),
            effort=self.effort[i].copy(),
            ee_quat=self.ee_quat[i].copy(),
            ee_gyro=self.ee_gyro[i].copy(),
            base_vel=self.base_vel[i].copy(),
            base_pose=self.base_pose[i].copy(),
            images={c: self.image(c, i) for c in cams},
        )

    def action_at(self, i: int) -> Action:
        """Step ``i``'s recorded action."""
        return Action(qpos=self.action[i].copy(), base_vel=self.base_action[i].copy(), spec=self.layout)

    def segments(self, trainable: bool = False) -> list[tuple[str, int, int]]:
        """Subtask segments ``(name, start, end_exclusive)``; steps after the last mark belong to none.

        With ``trainable``, each segment starts after its last policy-chosen step: what is left
        are the demonstration or correction steps a policy should imitate (a segment that ends
        on a policy step is dropped)."""
        out = []
        start = 0
        policy = STEP_SOURCES.index("policy")
        for name, end in self.marks:
            s = start
            if trainable:
                chosen = np.flatnonzero(self.step_source[start : end + 1] == policy)
                s = start + int(chosen[-1]) + 1 if len(chosen) else start
            if s <= end:
                out.append((name, s, end + 1))
            start = end + 1
        return out

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> EpisodeReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
