"""A disk cache of the frames a policy trains on: each segment's camera images decoded, cropped
and resized once, then read back as one uint8 array.

Decoding the JPEG frames of 200 episodes x 3 cameras takes minutes on two cores, and a training
does it at every start: a resume, each aggregation round's fine-tuning, every variant of an
ablation on the same data. An entry is keyed by the episode file (its resolved path, size and
modification time), the span, the cameras, the frame size and the crops, so an edited or
re-recorded episode is never served stale frames. Entries are plain ``.npy`` files written
atomically; deleting the folder at any time is safe. ``ROBOMATCH_CACHE`` moves it
(default ``~/.cache/robomatch``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hardware.atomic_file import atomic_path

log = logging.getLogger(__name__)

CACHE_VERSION = 1
"""Bumped when the preparation of frames changes (resize, crop): older entries are not read."""


def default_cache_dir() -> Path:
    """``$ROBOMATCH_CACHE/frames``, else ``~/.cache/robomatch/frames``."""
    root = os.environ.get("ROBOMATCH_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "robomatch") / "frames"


def entry_key(
    episode: Path,
    span: tuple[int, int],
    cameras: Sequence[str],
    image_size: tuple[int, int],
    crops: dict[str, Any],
) -> str:
    """The entry's name: a hash of everything the prepared frames depend on."""
    st = episode.stat()
    parts = {
        "version": CACHE_VERSION,
        "episode": str(episode.resolve()),
        "size": st.st_size,
        "mtime_ns": st.st_mtime_ns,
        "span": list(span),
        "cameras": list(cameras),
        "image_size": list(image_size),
        "crops": {c: list(crops[c]) for c in sorted(crops) if c in cameras},
    }
    return hashlib.sha1(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def cached_frames(
    cache_dir: Path,
    key: str,
    shape: tuple[int, ...],
    prepare: Callable[[], NDArray[np.uint8]],
) -> NDArray[np.uint8]:
    """The entry ``key`` if it holds an array of ``shape``; else ``prepare()``, stored for next time
    (a cache that cannot be written only logs: the frames are still returned)."""
    path = cache_dir / key[:2] / f"{key}.npy"
    try:
        frames: NDArray[np.uint8] = np.load(path, allow_pickle=False)
        if frames.shape == shape and frames.dtype == np.uint8:
            return frames
        log.warning("frame cache entry %s has shape %s, not %s: prepared again", path, frames.shape, shape)
    except FileNotFoundError:
        pass
    except (OSError, ValueError) as exc:  # a truncated or foreign file: prepare again, overwrite it
        log.warning("frame cache entry %s is unreadable (%s): prepared again", path, exc)
    frames = prepare()
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.save(f, frames, allow_pickle=False)
    except OSError as exc:
        log.warning("could not write the frame cache in %s (%s); training goes on without it", cache_dir, exc)
    return frames
