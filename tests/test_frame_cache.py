"""The training frame cache: real episode files on disk, decoded once, read back the same, and
never served stale for an edited episode or other preparation settings."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from pvedp_support import write_demo

from skills import data
from skills.data import load_segments
from skills.frame_cache import cached_frames, entry_key

CROP = {"cam_high": (0.1, 0.2, 0.9, 0.8)}


def _load(paths: list[Path], cache: Path | None, size: tuple[int, int] = (24, 32)) -> list[data.Segment]:
    return load_segments(paths, ("cam_high",), size, subtask="reach", crops=CROP, cache_dir=cache)


def test_a_second_load_reads_the_cache_and_gives_the_same_frames(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    paths = [write_demo(tmp_path / "demos", seed=i) for i in range(2)]
    cache = tmp_path / "cache"
    fresh = _load(paths, None)
    first = _load(paths, cache)
    assert len(list(cache.rglob("*.npy"))) == 2  # one entry per segment
    calls = {"n": 0}
    real = data.prepare_frame

    def counted(*a: object, **k: object) -> np.ndarray:
        calls["n"] += 1
        return real(*a, **k)  # type: ignore[arg-type]

    monkeypatch.setattr(data, "prepare_frame", counted)
    again = _load(paths, cache)
    assert calls["n"] == 0  # nothing decoded the second time
    for a, b, c in zip(fresh, first, again, strict=True):
        assert a.images.dtype == c.images.dtype == np.uint8
        assert np.array_equal(a.images, b.images) and np.array_equal(a.images, c.images)
        assert np.array_equal(a.state, c.state) and np.array_equal(a.action, c.action)
    _load(paths, cache, size=(16, 16))  # another frame size is another entry, not a reshaped one
    assert calls["n"] > 0 and len(list(cache.rglob("*.npy"))) == 4


def test_an_edited_episode_or_a_broken_entry_is_prepared_again(tmp_path: Path) -> None:
    path = write_demo(tmp_path / "demos", seed=0)
    cache = tmp_path / "cache"
    _load([path], cache)
    (entry,) = cache.rglob("*.npy")
    entry.write_bytes(b"not an array")  # a truncated write from a crash
    (seg,) = _load([path], cache)
    assert np.array_equal(seg.images, _load([path], None)[0].images)
    assert np.load(entry).shape == seg.images.shape  # rewritten whole
    st = path.stat()
    key = entry_key(path, (seg.start, seg.end), ("cam_high",), (24, 32), CROP)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))  # the episode was re-recorded
    assert entry_key(path, (seg.start, seg.end), ("cam_high",), (24, 32), CROP) != key


def test_an_unwritable_cache_only_costs_the_decoding(tmp_path: Path) -> None:
    blocker = tmp_path / "cache"
    blocker.write_text("a file where the folder should be")
    frames = cached_frames(blocker, "ab" * 20, (2, 1, 4, 4, 3), lambda: np.ones((2, 1, 4, 4, 3), np.uint8))
    assert frames.shape == (2, 1, 4, 4, 3) and frames.sum() == 2 * 48
