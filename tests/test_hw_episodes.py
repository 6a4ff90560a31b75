"""Episode files: round trip of every field, marks and segments, JPEG, crash safety, low rate."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hw_fixtures import make_action, make_obs

from hardware.episodes import EpisodeFormatError, EpisodeReader, EpisodeWriter, list_episodes
from hardware.interface import RobotSpec

ROOT = Path(__file__).resolve().parents[1]
CAMS = ("cam_high", "cam_left_wrist")


def record(directory: Path, n: int, seed: int = 0, compress: str = "none", dt: float = 0.02, **kw: object):
    rng = np.random.default_rng(seed)
    obs_list, act_list = [], []
    with EpisodeWriter(
        directory, task="transfer_cube", instruction="move the cube", compress=compress, cameras=CAMS, **kw
    ) as w:  # type: ignore[arg-type]
        for i in range(n):
            o, a = make_obs(i, rng, CAMS, dt=dt), make_action(rng)
            w.add(o, a)
            obs_list.append(o)
            act_list.append(a)
            if i in (3, 7):
                w.mark_subtask_end("grasp" if i == 3 else "lift")
    return w.path, obs_list, act_list


def test_round_trip_keeps_every_field_marks_and_segments(tmp_path: Path) -> None:
    spec = RobotSpec(joint_lower=tuple([-1.0] * 14), joint_upper=tuple([1.0] * 14))
    path, obs, acts = record(tmp_path, 10, spec=spec)
    assert path == tmp_path / "episode_000000.hdf5"
    assert list_episodes(tmp_path) == [path]
    with EpisodeReader(path) as r:
        assert len(r) == 10
        np.testing.assert_array_equal(r.qpos, np.stack([o.qpos for o in obs]))
        np.testing.assert_array_equal(r.qvel, np.stack([o.qvel for o in obs]))
        np.testing.assert_array_equal(r.effort, np.stack([o.effort for o in obs]))
        np.testing.assert_array_equal(r.ee_quat, np.stack([o.ee_quat for o in obs]))
        assert r.ee_quat.shape == (10, 2, 4)
        np.testing.assert_array_equal(r.base_pose, np.stack([o.base_pose for o in obs]))
        np.testing.assert_array_equal(r.base_vel, np.stack([o.base_vel for o in obs]))
        np.testing.assert_array_equal(r.action, np.stack([a.qpos for a in acts]))
        np.testing.assert_array_equal(r.base_action, np.stack([a.base_vel for a in acts]))
        np.testing.assert_allclose(r.timestamps, np.arange(10) * 0.02)
        assert r.cameras == CAMS
        imgs = r.images("cam_left_wrist")
        assert imgs.shape == (10, 48, 64, 3) and imgs.dtype == np.uint8
        np.testing.assert_array_equal(imgs[5], obs[5].images["cam_left_wrist"])
        np.testing.assert_array_equal(r.image("cam_high", -1), obs[9].images["cam_high"])
        assert r.marks == [("grasp", 3), ("lift", 7)]
        assert r.segments() == [("grasp", 0, 4), ("lift", 4, 8)]
        assert r.meta["task"] == "transfer_cube" and r.meta["instruction"] == "move the cube"
        assert r.meta["fps"] == 50.0 and r.meta["version"] == 2 and r.meta["compress"] == "none"
        assert r.step_source.tolist() == [0] * 10  # recorded steps default to demonstration
        assert r.meta["spec"] == spec
        assert r.meta["mean_rate_hz"] == pytest.approx(50.0)
        assert r.meta["low_rate"] is False
        with pytest.raises(KeyError, match="cam_right_wrist"):
            r.image("cam_right_wrist", 0)
        o = r.observation(6)
        np.testing.assert_array_equal(o.qpos, obs[6].qpos)
        np.testing.assert_array_equal(o.images["cam_high"], obs[6].images["cam_high"])
        assert o.t == pytest.approx(obs[6].t) and o.ee_quat.shape == (2, 4)
        np.testing.assert_array_equal(r.action_at(6).vector(), acts[6].vector())
    with h5py.File(path) as f:  # the ALOHA layout itself, for tools that read it directly
        assert f["observations/images/cam_high"].chunks == (1, 48, 64, 3)
        assert f.attrs["sim"] == np.False_ and f.attrs["compress"] == np.False_
        assert f["/action"].shape == (10, 14) and f["/base_action"].shape == (10, 2)


def test_jpeg_episode_decodes_close_to_the_original(tmp_path: Path) -> None:
    path, obs, _ = record(tmp_path, 6, compress="jpeg")
    with EpisodeReader(path) as r:
        assert r.meta["compress"] == "jpeg"
        imgs = r.images("cam_high")
        assert imgs.shape == (6, 48, 64, 3)
        err = np.abs(imgs.astype(int) - np.stack([o.images["cam_high"] for o in obs]).astype(int)).mean()
        assert err < 4.0
    with h5py.File(path) as f:
        assert f.attrs["compress"] == np.True_
        assert f["compress_len"].shape == (2, 6)
        assert f["observations/images/cam_high"].ndim == 2


def test_jpeg_episode_is_much_smaller_than_raw(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    cams = ("cam_high",)
    sizes = {}
    for compress in ("none", "jpeg"):
        with EpisodeWriter(tmp_path / compress, task="t", cameras=cams, compress=compress) as w:  # type: ignore[arg-type]
            for i in range(30):
                w.add(make_obs(i, rng, cams, shape=(96, 128)), make_action(rng))
        sizes[compress] = w.path.stat().st_size
    raw_images = 30 * 96 * 128 * 3
    assert sizes["none"] > raw_images
    assert sizes["jpeg"] < 0.3 * raw_images  # the zero padding of the JPEG rows takes no disk space


def test_indices_follow_on_and_low_rate_is_flagged(tmp_path: Path) -> None:
    record(tmp_path, 3)
    path, _, _ = record(tmp_path, 5, dt=1 / 30)
    assert path.name == "episode_000001.hdf5"
    with EpisodeReader(path) as r:
        assert r.meta["mean_rate_hz"] == pytest.approx(30.0)
        assert r.meta["low_rate"] is True


def test_two_recorders_in_one_directory_never_share_an_index(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    a, b = EpisodeWriter(tmp_path, task="t"), EpisodeWriter(tmp_path, task="t")
    assert (a.index, b.index) == (0, 1)
    with pytest.raises(FileExistsError, match="another writer"):
        EpisodeWriter(tmp_path, task="t", index=1)
    for w in (b, a):
        w.add(make_obs(0, rng), make_action(rng))
        w.close()
    with pytest.raises(FileExistsError, match="already exists"):
        EpisodeWriter(tmp_path, task="t", index=0)
    assert [p.name for p in list_episodes(tmp_path)] == ["episode_000000.hdf5", "episode_000001.hdf5"]


def test_marks_that_would_make_an_empty_subtask_are_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    w = EpisodeWriter(tmp_path, task="t")
    with pytest.raises(ValueError, match="before any step"):
        w.mark_subtask_end("a")
    w.add(make_obs(0, rng), make_action(rng))
    w.mark_subtask_end("a")
    with pytest.raises(ValueError, match="would be empty"):
        w.mark_subtask_end("b")
    w.discard()
    assert list(tmp_path.iterdir()) == []


def test_exception_keeps_a_partial_that_never_reads_as_whole(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(RuntimeError, match="operator"), EpisodeWriter(tmp_path, task="t") as w:
        for i in range(4):
            w.add(make_obs(i, rng), make_action(rng))
        raise RuntimeError("operator pressed stop")
    assert list_episodes(tmp_path) == []
    partial = tmp_path / "episode_000000.hdf5.partial"
    assert partial.exists()
    with pytest.raises(EpisodeFormatError, match="incomplete"):
        EpisodeReader(partial)
    # a partial file renamed by hand still refuses to read as whole
    os.rename(partial, tmp_path / "episode_000000.hdf5")
    with pytest.raises(EpisodeFormatError, match="incomplete"):
        EpisodeReader(tmp_path / "episode_000000.hdf5")


class _InterruptedAt:
    """An observation whose field ``name`` raises KeyboardInterrupt, as Ctrl-C landing mid-``add`` does."""

    def __init__(self, obs: object, name: str) -> None:
        self._obs, self._name = obs, name

    def __getattr__(self, key: str) -> object:
        if key == self._name:
            raise KeyboardInterrupt
        return getattr(self._obs, key)


@pytest.mark.parametrize("compress", ["none", "jpeg"])
@pytest.mark.parametrize("field", ["qvel", "base_pose", "sim", "t"])
def test_ctrl_c_half_way_through_a_step_keeps_every_whole_step(tmp_path: Path, field: str, compress: str) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(KeyboardInterrupt), EpisodeWriter(tmp_path, task="t", cameras=CAMS, compress=compress) as w:  # type: ignore[arg-type]
        for i in range(5):
            w.add(make_obs(i, rng, CAMS), make_action(rng))
        w.add(_InterruptedAt(make_obs(5, rng, CAMS), field), make_action(rng))  # type: ignore[arg-type]
    with h5py.File(tmp_path / "episode_000000.hdf5.partial") as f:
        assert not f.attrs["complete"] and f.attrs["n_steps"] == 5
        for key in ("action", "base_action", "timestamps", "step_source", "observations/qpos", "observations/qvel"):
            assert len(f[key]) == 5, key
        for cam in CAMS:
            assert len(f[f"observations/images/{cam}"]) == 5, cam


def test_garbage_file_gives_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "episode_000000.hdf5"
    bad.write_bytes(b"\x89HDF\r\n" + os.urandom(200))
    with pytest.raises(EpisodeFormatError, match="not a readable HDF5 episode"):
        EpisodeReader(bad)


def test_sigkill_mid_episode_leaves_finished_episodes_readable(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import sys, time
        import numpy as np
        sys.path.insert(0, {str(ROOT / "tests")!r})
        from hw_fixtures import make_action, make_obs
        from hardware.episodes import EpisodeWriter
        rng = np.random.default_rng(1)
        cams = ("cam_high",)
        for ep in range(2):
            with EpisodeWriter({str(tmp_path)!r}, task="t", cameras=cams) as w:
                for i in range(20):
                    w.add(make_obs(i, rng, cams), make_action(rng))
                w.mark_subtask_end("all")
        w = EpisodeWriter({str(tmp_path)!r}, task="t", cameras=cams)
        i = 0
        while True:
            w.add(make_obs(i, rng, cams), make_action(rng))
            i += 1
            if i == 300:
                print("recording", flush=True)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.strip() == "recording"
        time.sleep(0.05)  # kill while it is still writing frames
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    episodes = list_episodes(tmp_path)
    assert [p.name for p in episodes] == ["episode_000000.hdf5", "episode_000001.hdf5"]
    for p in episodes:
        with EpisodeReader(p) as r:
            assert len(r) == 20 and r.marks == [("all", 19)]
            assert r.images("cam_high").shape == (20, 48, 64, 3)
    leftovers = [p for p in tmp_path.iterdir() if p not in episodes]
    assert [p.name for p in leftovers] == [".episode_000002.hdf5.tmp"]
    with pytest.raises(EpisodeFormatError):
        EpisodeReader(leftovers[0])
    # the next recorder does not reuse the killed episode's index
    path, _, _ = record(tmp_path, 2)
    assert path.name == "episode_000003.hdf5"
