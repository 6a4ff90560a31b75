"""Demonstrations -> training windows for chunked policies.

Episodes (``hardware.episodes``) are cut into segments: one per subtask mark for a per-subtask
dataset (the paper's step-wise saving: each subtask trains its own policy) or the whole episode
for the end-to-end baseline. A window at step t holds the ``n_obs_steps`` observations ending at
t and the ``horizon`` actions starting at the first of them; indices outside the segment repeat
its first / last step, so a chunk near the end of a subtask learns to hold still.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from hardware.episodes import STEP_SOURCES, EpisodeReader, list_episodes

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

DATA_FORMAT_VERSION = 1


@dataclass
class Segment:
    """A contiguous run of steps from one episode, with everything a policy is trained on."""

    episode: str
    name: str | None
    """Subtask name, or None for a whole episode."""
    start: int
    end: int
    """Exclusive, in the episode's step numbering."""
    state: NDArray[np.float32]
    """(T, S) proprioception: qpos then, with quaternions, each arm's ee_quat (``RobotDims.state_dim``)."""
    action: NDArray[np.float32]
    """(T, A) joint targets then the base command, the ``Action.vector()`` layout (``RobotSpec.action_dim``)."""
    images: NDArray[np.uint8]
    """(T, n_cams, H, W, 3) frames resized to the policy's image size."""
    aux: NDArray[np.float32] | None = None
    """(T, 3 K) training-only targets: the positions of the K requested objects (simulated
    episodes' recorded poses), or None when none were asked for."""

    def __len__(self) -> int:
        return self.end - self.start


def resize_frame(image: NDArray[np.uint8], size: tuple[int, int]) -> NDArray[np.uint8]:
    """Resize an HxWx3 frame to ``size`` = (H, W) (area averaging when shrinking)."""
    h, w = size
    if image.shape[:2] == (h, w):
        return image
    interp = cv2.INTER_AREA if image.shape[0] >= h else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(image, (w, h), interpolation=interp), dtype=np.uint8)


Crop = tuple[float, float, float, float]
"""A region of a frame as fractions of its size: (top, left, bottom, right), each in [0, 1]."""


def crop_frame(image: NDArray[np.uint8], crop: Crop | None) -> NDArray[np.uint8]:
    """The ``crop`` region of an HxWx3 frame (fractions, so it holds at any source resolution)."""
    if crop is None:
        return image
    h, w = image.shape[:2]
    top, left, bottom, right = crop
    y0, y1 = int(round(top * h)), max(int(round(bottom * h)), int(round(top * h)) + 1)
    x0, x1 = int(round(left * w)), max(int(round(right * w)), int(round(left * w)) + 1)
    return image[y0:y1, x0:x1]


def prepare_frame(image: NDArray[np.uint8], size: tuple[int, int], crop: Crop | None = None) -> NDArray[np.uint8]:
    """What a policy sees of a camera frame: its ``crop`` region resized to ``size`` = (H, W).

    Training data and every policy at run time go through this one function, so a skill sees
    exactly the pixels it was trained on."""
    return resize_frame(crop_frame(image, crop), size)


def proprio(qpos: FloatArray, ee_quat: FloatArray, quat: bool) -> FloatArray:
    """(T, J), (T, arms, 4) -> (T, J [+ 4 arms]): the same layout as ``Observation.proprio``."""
    if not quat:
        return np.asarray(qpos, dtype=np.float64)
    return np.concatenate([qpos, np.asarray(ee_quat).reshape(len(qpos), -1)], axis=1)


def episode_paths(data: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> list[Path]:
    """A directory of episodes, or an explicit list of files."""
    if isinstance(data, str | os.PathLike):
        root = Path(data)
        paths = [root] if root.is_file() else list_episodes(root)
    else:
        paths = [Path(p) for p in data]
    if not paths:
        raise FileNotFoundError(f"no episode files (episode_NNNNNN.hdf5) found in {data}")
    return paths


def subtask_names(paths: Sequence[Path]) -> list[str]:
    """Every subtask name marked in any of the episodes, in first-seen order."""
    names: list[str] = []
    for p in paths:
        with EpisodeReader(p) as r:
            for name, _ in r.marks:
                if name not in names:
                    names.append(name)
    return names


def load_segments(
    paths: Sequence[Path],
    cameras: Sequence[str],
    image_size: tuple[int, int],
    subtask: str | None = None,
    quat: bool = True,
    crops: dict[str, Crop] | None = None,
    aux_objects: Sequence[str] = (),
    cache_dir: Path | None = None,
) -> list[Segment]:
    """Read episodes into segments: the ``subtask`` segment of each (skipping episodes without
    it), or, with ``subtask=None``, each whole episode. Frames are cut to ``crops[camera]``
    (when given) and resized to ``image_size``. ``aux_objects`` adds each named object's
    recorded position as training targets (an episode without them is an error). With
    ``cache_dir`` the prepared frames are kept there and read back on the next load
    (``skills.frame_cache``)."""
    from skills.frame_cache import cached_frames, entry_key

    crops = crops or {}
    segments: list[Segment] = []
    for p in paths:
        with EpisodeReader(p) as r:
            spans: list[tuple[str | None, int, int]]
            if subtask is None:  # the whole episode, or what follows a policy's last step (a correction)
                chosen = np.flatnonzero(r.step_source == STEP_SOURCES.index("policy"))
                start = int(chosen[-1]) + 1 if len(chosen) else 0
                spans = [(None, start, len(r))] if start < len(r) else []
                if not spans:
                    log.warning("episode %s ends on a policy step: nothing in it to imitate; skipped", p.name)
                    continue
            else:
                spans = [(n, s, e) for n, s, e in r.segments(trainable=True) if n == subtask]
                if not spans:
                    log.warning("episode %s has no segment %r (marks: %s); skipped", p.name, subtask, r.marks)
                    continue
            missing = [c for c in cameras if c not in r.cameras]
            if missing:
                raise KeyError(f"episode {p} has no camera(s) {missing}; it has {list(r.cameras)}")
            state = proprio(r.qpos, r.ee_quat, quat)
            action = np.concatenate([r.action, r.base_action], axis=1)
            aux = object_positions(r, aux_objects) if aux_objects else None
            for name, s, e in spans:
                prepare = functools.partial(_prepared_frames, r, s, e, cameras, image_size, crops)
                if cache_dir is None or not cameras:
                    frames = prepare()
                else:
                    key = entry_key(p, (s, e), cameras, image_size, dict(crops))
                    frames = cached_frames(cache_dir, key, (e - s, len(cameras), *image_size, 3), prepare)
                segments.append(
                    Segment(
                        episode=p.name,
                        name=name,
                        start=s,
                        end=e,
                        state=state[s:e].astype(np.float32),
                        action=action[s:e].astype(np.float32),
                        images=frames,
                        aux=aux[s:e] if aux is not None else None,
                    )
                )
    if not segments:
        what = f"a {subtask!r} segment" if subtask else "any steps"
        raise ValueError(f"none of the {len(paths)} episodes has {what}")
    return segments


def _prepared_frames(
    reader: EpisodeReader,
    start: int,
    end: int,
    cameras: Sequence[str],
    image_size: tuple[int, int],
    crops: dict[str, Crop],
) -> NDArray[np.uint8]:
    """Steps ``start:end`` of the cameras, decoded, cropped and resized: (T, n_cams, H, W, 3)."""
    frames = np.zeros((end - start, len(cameras), *image_size, 3), dtype=np.uint8)
    for i in range(start, end):
        for c, cam in enumerate(cameras):
            frames[i - start, c] = prepare_frame(reader.image(cam, i), image_size, crops.get(cam))
    return frames


def object_positions(reader: EpisodeReader, names: Sequence[str]) -> NDArray[np.float32]:
    """(T, 3 K) positions of the named objects from a simulated episode's recorded poses.

    ``"cube"`` is the cube's position in the world; ``"cube@left"`` (or ``@right``) is the cube's
    position in that gripper's frame (grip point at the origin, by forward kinematics of the
    recorded joints), what the last centimetres of a grasp depend on."""
    parsed = [_aux_name(n) for n in names]
    missing = sorted({obj for obj, _ in parsed if obj not in reader.object_poses})
    if missing:
        have = sorted(reader.object_poses)
        raise ValueError(
            f"episode {reader.path} has no recorded pose for {missing} (it has {have or 'none'}): auxiliary "
            "object targets need simulated episodes recorded with object poses (robomatch collect records them)"
        )
    columns = []
    for obj, side in parsed:
        world = reader.object_poses[obj][:, :3]
        columns.append(world if side is None else _in_gripper_frame(world, reader.qpos, reader.base_pose, side))
    return np.concatenate(columns, axis=1).astype(np.float32)


def _aux_name(name: str) -> tuple[str, str | None]:
    """``"cube"`` -> ("cube", None); ``"cube@left"`` -> ("cube", "left")."""
    obj, _, side = name.partition("@")
    if side and side not in ("left", "right"):
        raise ValueError(f"auxiliary target {name!r}: the frame after '@' must be 'left' or 'right'")
    return obj, side or None


def _in_gripper_frame(world: NDArray[Any], qpos: NDArray[Any], base_pose: NDArray[Any], side: str) -> NDArray[Any]:
    """Per step, world points -> the ``side`` gripper's frame (base frame from the recorded odometry),
    for the whole episode in one numpy pass (forward kinematics of every step at once)."""
    from hardware.kinematics import arm_fk_many, quat_rotate

    first = 0 if side == "left" else 7
    pos, quat = arm_fk_many(side, np.asarray(qpos, dtype=np.float64)[:, first : first + 6])
    world = np.asarray(world, dtype=np.float64)
    base = np.asarray(base_pose, dtype=np.float64)
    # world_to_base for every step: translate to the base, rotate by -theta about z
    dx, dy = world[:, 0] - base[:, 0], world[:, 1] - base[:, 1]
    c, s = np.cos(base[:, 2]), np.sin(base[:, 2])
    in_base = np.stack([c * dx + s * dy, -s * dx + c * dy, world[:, 2]], axis=1)
    inverse = quat * np.array([1.0, -1.0, -1.0, -1.0])
    out: NDArray[Any] = quat_rotate(inverse, in_base - pos)
    return out


def fingerprint(paths: Sequence[Path], subtask: str | None, extra: dict[str, Any] | None = None) -> str:
    """SHA-256 over the episodes' proprioception, actions and marks plus the selection: two
    trainings with the same fingerprint saw the same demonstrations."""
    h = hashlib.sha256()
    h.update(f"v{DATA_FORMAT_VERSION}|subtask={subtask}|{sorted((extra or {}).items())}".encode())
    for p in paths:
        with EpisodeReader(p) as r:
            h.update(p.name.encode())
            for arr in (r.qpos, r.ee_quat, r.action, r.base_action, r.step_source):
                h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
            h.update(repr(r.marks).encode())
    return h.hexdigest()


class WindowDataset:
    """All windows of a list of segments, gathered in vectorised batches.

    Arrays of every segment are concatenated once; a window is (segment, step). ``batch``
    returns normalised numpy arrays; ``__getitem__`` one window (for generic samplers).
    """

    def __init__(self, segments: Sequence[Segment], n_obs_steps: int, horizon: int) -> None:
        if not segments:
            raise ValueError("a window dataset needs at least one segment")
        self.n_obs_steps = n_obs_steps
        self.horizon = horizon
        self.segments = list(segments)
        self.state = np.concatenate([s.state for s in segments])
        self.action = np.concatenate([s.action for s in segments])
        self.images = np.concatenate([s.images for s in segments])
        with_aux = [s.aux is not None for s in segments]
        if any(with_aux) and not all(with_aux):
            raise ValueError("either every segment has auxiliary targets or none does")
        self.aux: NDArray[np.float32] | None = (
            np.concatenate([s.aux for s in segments if s.aux is not None]) if all(with_aux) else None
        )
        lengths = np.array([len(s) for s in segments])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self._seg_start = np.repeat(starts, lengths)
        self._seg_last = np.repeat(starts + lengths - 1, lengths)
        self._index = np.arange(len(self.state))
        self._obs_offsets = np.arange(-n_obs_steps + 1, 1)
        self._act_offsets = np.arange(-n_obs_steps + 1, -n_obs_steps + 1 + horizon)
        self.normalizer: Any = None

    def __len__(self) -> int:
        return len(self._index)

    def set_normalizer(self, normalizer: Any) -> None:
        """A ``MinMaxNormalizer`` (state, action) applied to every batch."""
        self.normalizer = normalizer

    @property
    def has_aux(self) -> bool:
        return self.aux is not None

    def fit_stats(self) -> dict[str, FloatArray]:
        """The arrays min-max statistics are fitted on (``aux`` too when the segments have it)."""
        stats = {"state": self.state.astype(np.float64), "action": self.action.astype(np.float64)}
        if self.aux is not None:
            stats["aux"] = self.aux.astype(np.float64)
        return stats

    def batch(self, indices: NDArray[np.int64]) -> dict[str, NDArray[Any]]:
        """Windows at flat step ``indices``: state (B, n_obs, S), images (B, n_obs, n_cams, H, W, 3),
        action (B, horizon, A) and, with auxiliary targets, aux (B, 3 K) at the newest step."""
        idx = self._index[indices][:, None]
        lo = self._seg_start[indices][:, None]
        hi = self._seg_last[indices][:, None]
        obs_idx = np.clip(idx + self._obs_offsets, lo, hi)
        act_idx = np.clip(idx + self._act_offsets, lo, hi)
        state = self.state[obs_idx]
        action = self.action[act_idx]
        if self.normalizer is not None:
            state = self.normalizer.normalize("state", state).astype(np.float32)
            action = self.normalizer.normalize("action", action).astype(np.float32)
        out = {"state": state, "images": self.images[obs_idx], "action": action}
        if self.aux is not None:
            aux = self.aux[idx[:, 0]]
            if self.normalizer is not None and "aux" in self.normalizer.stats:
                aux = self.normalizer.normalize("aux", aux).astype(np.float32)
            out["aux"] = aux
        return out

    def __getitem__(self, i: int) -> dict[str, NDArray[Any]]:
        b = self.batch(np.array([i]))
        return {k: v[0] for k, v in b.items()}
