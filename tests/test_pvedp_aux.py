"""The auxiliary object-position loss: recorded object poses in episodes, targets in the windows,
and an encoder that learns where the object is from the pixels alone."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
import pytest
import torch
from pvedp_support import write_demo

from hardware.episodes import EpisodeReader, EpisodeWriter
from hardware.interface import Action, Observation, SimState
from skills.data import WindowDataset, episode_paths, fingerprint, load_segments
from skills.pvedp.checkpoint import load_checkpoint
from skills.pvedp.config import preset
from skills.pvedp.model import images_to_tensor
from skills.pvedp.train import train

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def posed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("posed")
    for seed in range(3):
        write_demo(d, steps=40, seed=seed, with_poses=True)
    return d


def _obs(t: int, poses: dict[str, np.ndarray]) -> Observation:
    return Observation.at_rest(
        np.zeros(14), t=t * 0.02, images={"cam_high": np.zeros((8, 8, 3), np.uint8)}, sim=SimState(object_poses=poses)
    )


def test_episodes_record_each_objects_pose_per_step(posed: Path) -> None:
    with EpisodeReader(episode_paths(posed)[0]) as r:
        assert set(r.object_poses) == {"square"}
        poses = r.object_poses["square"]
        assert poses.shape == (len(r), 7)
        assert poses[0, 0] == 0.0 and poses[5, 0] == pytest.approx(5 / 20)
        np.testing.assert_array_equal(poses[:, 3:], np.tile([1.0, 0, 0, 0], (len(r), 1)))


def test_an_episode_whose_objects_change_records_no_poses(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    w = EpisodeWriter(tmp_path, task="t", durable=False)
    cube = np.array([0.1, 0.2, 0.3, 1, 0, 0, 0])
    w.add(_obs(0, {"cube": cube}), Action(qpos=np.zeros(14)))
    with caplog.at_level(logging.WARNING):
        w.add(_obs(1, {"cube": cube, "peg": cube}), Action(qpos=np.zeros(14)))
    w.add(_obs(2, {"cube": cube}), Action(qpos=np.zeros(14)))
    with EpisodeReader(w.close()) as r:
        assert r.object_poses == {}
    assert "object set changed" in caplog.text


def test_windows_carry_the_newest_steps_normalised_object_position(posed: Path) -> None:
    cfg = preset("tiny")
    segs = load_segments(episode_paths(posed), cfg.cameras, cfg.image_size, subtask=None, aux_objects=("square",))
    ds = WindowDataset(segs, cfg.n_obs_steps, cfg.horizon)
    assert ds.has_aux and "aux" in ds.fit_stats()
    raw = ds.batch(np.array([7]))["aux"]
    np.testing.assert_allclose(raw[0], [7 / 20, 0, 0], atol=1e-6)
    from skills.normalize import MinMaxNormalizer

    ds.set_normalizer(MinMaxNormalizer.fit(ds.fit_stats()))
    aux = ds.batch(np.arange(len(ds)))["aux"]
    assert aux.shape == (len(ds), 3)
    assert aux[:, 0].min() == pytest.approx(-1.0) and aux[:, 0].max() == pytest.approx(1.0)


def test_episodes_without_poses_give_a_clear_error(tmp_path: Path) -> None:
    ep = write_demo(tmp_path, steps=10)
    with pytest.raises(ValueError, match="no recorded pose for \\['square'\\].*robomatch collect"):
        load_segments([ep], ("cam_high",), (32, 32), aux_objects=("square",))
    cfg = preset("tiny").model_copy(update={"aux_objects": ("square",)})
    ds = WindowDataset(load_segments([ep], cfg.cameras, cfg.image_size), cfg.n_obs_steps, cfg.horizon)
    with pytest.raises(ValueError, match="asks for auxiliary targets"):
        train(cfg, ds, tmp_path / "out", steps=1, progress=False)


def test_the_encoder_learns_where_the_object_is_and_resume_keeps_the_aux_curve(posed: Path, tmp_path: Path) -> None:
    """Trained with the auxiliary loss, the saved model's head reads the square's column from the
    pixels of frames it predicts well (error far below the spread of positions); a resumed run
    continues the auxiliary loss curve."""
    base = preset("tiny")
    cfg = base.model_copy(
        update={
            "aux_objects": ("square",),
            # a 3x4 keypoint map (tiny's 32x32 with the stem's pool leaves 1x1: no "where" at all)
            "image_size": (48, 64),
            "encoder": base.encoder.model_copy(update={"stem_pool": False}),
            "train": base.train.model_copy(update={"batch_size": 16, "lr": 3e-3, "checkpoint_every": 150}),
        }
    )
    paths = episode_paths(posed)
    segs = load_segments(paths, cfg.cameras, cfg.image_size, subtask=None, aux_objects=cfg.aux_objects)
    fp = fingerprint(paths, None)
    out = tmp_path / "skill"
    train(
        cfg, WindowDataset(segs, cfg.n_obs_steps, cfg.horizon), out, steps=150, seed=0, progress=False, fingerprint=fp
    )
    result = train(
        cfg,
        WindowDataset(segs, cfg.n_obs_steps, cfg.horizon),
        out,
        steps=300,
        seed=0,
        resume=True,
        progress=False,
        fingerprint=fp,
    )
    rows = (out / "loss.csv").read_text().splitlines()
    assert rows[0] == "step,loss,aux"
    aux_curve = [float(r.split(",")[2]) for r in rows[1:]]
    assert len(aux_curve) == 300 // cfg.train.log_every
    assert np.mean(aux_curve[-5:]) < 0.2 * np.mean(aux_curve[:2])
    assert result.steps == 300

    ck = load_checkpoint(out)
    ds = WindowDataset(segs, cfg.n_obs_steps, cfg.horizon)
    ds.set_normalizer(ck.normalizer)
    batch = ds.batch(np.arange(len(ds)))
    with torch.no_grad():
        images = images_to_tensor(torch.from_numpy(batch["images"]))
        pred = ck.model.aux_predict(ck.model.frame_features(images)).numpy()
    err = np.abs(pred[:, 0] - batch["aux"][:, 0])
    assert np.median(err) < 0.15, f"median error {np.median(err):.3f} of a [-1, 1] range"


def test_cli_and_aggregation_carry_the_auxiliary_settings() -> None:
    from robomatch_bt.cli.aggregate import _carried_settings
    from robomatch_bt.cli.train import _config, register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    flags = ["train", "--data", "d", "--subtask", "s", "--out", "o", "--config", "cpu-crop"]
    custom = flags + ["--aux-objects", "cube,peg", "--aux-weight", "0.5", "--hide-state", "grippers", "--shift", "4"]
    cfg = _config(parser.parse_args(custom))
    assert cfg.aux_objects == ("cube", "peg") and cfg.aux_dim == 6 and cfg.train.aux_weight == 0.5
    rebuilt = _config(parser.parse_args(flags + _carried_settings(cfg)))
    assert rebuilt.model_dump() == cfg.model_dump()
    assert _carried_settings(_config(parser.parse_args(flags))) == []
    # Table V's plain DP: FE-EMA and the quaternions off (an aggregation round refused it before)
    dp = _config(parser.parse_args([*custom, "--no-fe-ema", "--no-quat"]))
    assert not dp.fe_ema and not dp.quat
    assert _config(parser.parse_args(flags + _carried_settings(dp))).model_dump() == dp.model_dump()
    # ACT (no FE-EMA; quaternions off by default): what it was trained with comes back
    act = ["train", "--policy", "act", "--data", "d", "--subtask", "s", "--out", "o", "--config", "cpu-crop"]
    act_cfg = _config(parser.parse_args([*act, "--hide-state", "grippers", "--shift", "4"]))
    assert _config(parser.parse_args(act + _carried_settings(act_cfg))).model_dump() == act_cfg.model_dump()


def test_a_target_in_a_grippers_frame_follows_the_gripper_not_the_world(tmp_path: Path) -> None:
    """``cube@left``: the object's position seen from the left grip point (base moved and turned),
    so a grasp's last centimetres have a target that does not depend on where the arm is."""
    from hardware.kinematics import arm_fk, quat_rotate
    from hardware.sim.model import base_to_world
    from skills.data import object_positions

    base = np.array([0.4, -0.2, 0.6])
    offset = np.array([0.02, -0.01, 0.005])  # in the gripper's own axes
    w = EpisodeWriter(tmp_path, task="t", durable=False)
    for t in range(4):
        q = np.zeros(14)
        q[:6] = [0.1 * t, -0.3, 0.4, 0.2, 0.5 - 0.1 * t, 0.3]
        ee = arm_fk("left", q[:6])
        cube = base_to_world(base, ee.pos + quat_rotate(ee.quat, offset))
        obs = _obs(t, {"cube": np.array([*cube, 1.0, 0, 0, 0])})
        obs.qpos, obs.base_pose = q, base
        w.add(obs, Action(qpos=q))
    path = w.close()
    with EpisodeReader(path) as r:
        targets = object_positions(r, ["cube", "cube@left"])
    assert targets.shape == (4, 6)
    np.testing.assert_allclose(targets[:, 3:], np.tile(offset, (4, 1)), atol=1e-6)
    assert np.ptp(targets[:, 0]) > 0.01  # the world position moves with the arm; the gripper-frame one does not
    with EpisodeReader(path) as r, pytest.raises(ValueError, match="'left' or 'right'"):
        object_positions(r, ["cube@middle"])
