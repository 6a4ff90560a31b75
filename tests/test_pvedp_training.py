"""PVE-DP data windows, subtask split, overfitting, checkpoints and resume, on real episode files."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from pvedp_support import observation_from, write_demo

from hardware.episodes import EpisodeReader
from skills.data import WindowDataset, episode_paths, fingerprint, load_segments, resize_frame, subtask_names
from skills.library import SkillLibrary, write_skill_json
from skills.pvedp.checkpoint import CheckpointError, load_checkpoint
from skills.pvedp.config import preset
from skills.pvedp.policy import PVEDPPolicy
from skills.pvedp.train import random_shift, train

torch.set_num_threads(1)

OVERFIT_STEPS = 1000
DEMO_STEPS = 16


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("eps")
    for seed in range(3):
        write_demo(d, steps=40, seed=seed)
    return d


@pytest.fixture(scope="module")
def overfit(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object, Path]:
    """A tiny policy trained on one short demonstration."""
    d = tmp_path_factory.mktemp("one")
    ep = write_demo(d / "eps", steps=DEMO_STEPS, seed=7)
    cfg = preset("tiny")
    segs = load_segments([ep], cfg.cameras, cfg.image_size, subtask=None, quat=cfg.quat)
    ds = WindowDataset(segs, cfg.n_obs_steps, cfg.horizon)
    out = d / "skill"
    result = train(cfg, ds, out, steps=OVERFIT_STEPS, seed=0, progress=False, fingerprint=fingerprint([ep], None))
    write_skill_json(out, "synthetic_all", subtask=None, task="synthetic")
    return out, result, ep


def test_windows_pad_at_segment_edges(episodes: Path) -> None:
    cfg = preset("tiny")
    paths = episode_paths(episodes)
    assert len(paths) == 3
    segs = load_segments(paths[:1], cfg.cameras, cfg.image_size, subtask=None, quat=True)
    assert len(segs) == 1 and len(segs[0]) == 40
    ds = WindowDataset(segs, n_obs_steps=2, horizon=8)
    assert len(ds) == 40
    with EpisodeReader(paths[0]) as r:
        b = ds.batch(np.array([0, 10, 39]))
        assert b["state"].shape == (3, 2, 22) and b["action"].shape == (3, 8, 16)
        assert b["images"].shape == (3, 2, 1, 32, 32, 3) and b["images"].dtype == np.uint8
        # step 0: the missing earlier observation repeats step 0
        np.testing.assert_allclose(b["state"][0, 0, :14], r.qpos[0], rtol=1e-6)
        np.testing.assert_allclose(b["state"][0, 1, :14], r.qpos[0], rtol=1e-6)
        np.testing.assert_allclose(b["state"][0, 1, 14:], r.ee_quat[0].ravel(), rtol=1e-6)
        # step 10: observations 9, 10; actions from 9 on
        np.testing.assert_allclose(b["state"][1, :, :14], r.qpos[9:11], rtol=1e-6)
        np.testing.assert_allclose(b["action"][1, :, :14], r.action[9:17], rtol=1e-6)
        # the last step's chunk holds the last action
        np.testing.assert_allclose(b["action"][2, 1:, :14], np.repeat(r.action[39:40], 7, axis=0), rtol=1e-6)
        np.testing.assert_array_equal(b["images"][1, 1, 0], resize_frame(r.image("cam_high", 10), (32, 32)))


def test_subtask_split_cuts_at_the_marks(episodes: Path) -> None:
    paths = episode_paths(episodes)
    assert subtask_names(paths) == ["reach", "lift"]
    reach = load_segments(paths, ("cam_high",), (32, 32), subtask="reach")
    lift = load_segments(paths, ("cam_high",), (32, 32), subtask="lift", quat=False)
    assert [(s.start, s.end) for s in reach] == [(0, 20)] * 3
    assert [(s.start, s.end) for s in lift] == [(20, 40)] * 3
    assert lift[0].state.shape == (20, 14)
    with EpisodeReader(paths[1]) as r:
        np.testing.assert_allclose(lift[1].action[:, :14], r.action[20:40], rtol=1e-6)
    # windows never cross from one subtask into the next
    ds = WindowDataset(reach, n_obs_steps=2, horizon=8)
    last = ds.batch(np.array([19]))
    np.testing.assert_allclose(last["action"][0, 1:, :14], np.repeat(reach[0].action[19:20, :14], 7, axis=0))
    with pytest.raises(ValueError, match="'grasp'"):
        load_segments(paths, ("cam_high",), (32, 32), subtask="grasp")
    with pytest.raises(KeyError, match="cam_left_wrist"):
        load_segments(paths, ("cam_left_wrist",), (32, 32))
    assert fingerprint(paths, "reach") != fingerprint(paths, "lift")
    assert fingerprint(paths, "reach") == fingerprint(paths, "reach")


def _replay(policy: PVEDPPolicy, ep: Path, steps: int) -> tuple[np.ndarray, np.ndarray]:
    policy.reset()
    got, want = [], []
    with EpisodeReader(ep) as r:
        for i in range(steps):
            got.append(policy.act(observation_from(r, i)).vector())
            want.append(np.concatenate([r.action[i], r.base_action[i]]))
    return np.asarray(got), np.asarray(want)


@pytest.mark.slow
def test_tiny_config_overfits_one_demonstration(overfit: tuple[Path, object, Path]) -> None:
    out, result, ep = overfit
    assert result.first_loss / result.final_loss >= 10, (result.first_loss, result.final_loss)  # type: ignore[attr-defined]
    assert (out / "loss.csv").read_text().startswith("step,loss")
    assert (out / "loss.png").stat().st_size > 1000
    ck = load_checkpoint(out)
    policy = PVEDPPolicy(ck.model, ck.normalizer, seed=0)
    got, want = _replay(policy, ep, DEMO_STEPS)
    # in normalised units ([-1, 1] over each dimension's range): close to the demonstration
    err = np.abs(ck.normalizer.normalize("action", got) - ck.normalizer.normalize("action", want))
    assert float(err[:, :14].mean()) < 0.15, float(err[:, :14].mean())
    # and far closer than a policy that always outputs the mean action
    mean_err = np.abs(ck.normalizer.normalize("action", want) - ck.normalizer.normalize("action", want).mean(0))
    assert float(err[:, :14].mean()) < 0.35 * float(mean_err[:, :14].mean())


def test_checkpoint_round_trip_gives_identical_actions(overfit: tuple[Path, object, Path]) -> None:
    out, _, ep = overfit
    a = load_checkpoint(out)
    b = load_checkpoint(out)
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb)
    pa = PVEDPPolicy(a.model, a.normalizer, seed=3)
    pb = PVEDPPolicy(b.model, b.normalizer, seed=3)
    ga, _ = _replay(pa, ep, 10)
    gb, _ = _replay(pb, ep, 10)
    np.testing.assert_array_equal(ga, gb)
    ga2, _ = _replay(pa, ep, 10)  # reset reseeds: the same policy repeats itself
    np.testing.assert_array_equal(ga, ga2)
    # through the skill library, as the executive loads it; prefetching keeps the same outputs' shape
    lib = SkillLibrary.from_directory(out.parent)
    skill = lib.get("synthetic_all")
    assert skill.spec.task == "synthetic"
    assert isinstance(skill.policy, PVEDPPolicy)
    bg = PVEDPPolicy(a.model, a.normalizer, seed=3, background=True)
    try:
        gbg, want = _replay(bg, ep, 12)
    finally:
        bg.close()
    assert gbg.shape == want.shape and np.isfinite(gbg).all()


def test_corrupt_or_mismatched_checkpoint_gives_a_clear_error(
    overfit: tuple[Path, object, Path], tmp_path: Path
) -> None:
    import shutil

    src, _, _ = overfit
    # flipped bytes in the weights
    d = tmp_path / "flip"
    shutil.copytree(src, d)
    raw = bytearray((d / "model.safetensors").read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (d / "model.safetensors").write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(d)
    # truncated weights without the hash check: safetensors itself refuses
    d = tmp_path / "trunc"
    shutil.copytree(src, d)
    meta = json.loads((d / "checkpoint.json").read_text())
    meta.pop("weights_sha256")
    (d / "checkpoint.json").write_text(json.dumps(meta))
    (d / "model.safetensors").write_bytes((d / "model.safetensors").read_bytes()[:100])
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_checkpoint(d)
    # broken JSON
    d = tmp_path / "json"
    shutil.copytree(src, d)
    (d / "checkpoint.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_checkpoint(d)
    # a config that does not fit the weights (quaternions switched off)
    d = tmp_path / "mismatch"
    shutil.copytree(src, d)
    meta = json.loads((d / "checkpoint.json").read_text())
    meta["config"]["encoder"]["feature_dim"] = 24
    (d / "checkpoint.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="does not fit the config"):
        load_checkpoint(d)
    meta["config"]["encoder"]["feature_dim"] = 16
    meta["config"]["quat"] = False
    (d / "checkpoint.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="state 22"):
        load_checkpoint(d)
    # another format version
    meta["format_version"] = 99
    (d / "checkpoint.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="format_version 99"):
        load_checkpoint(d)
    with pytest.raises(CheckpointError, match="not a PVE-DP checkpoint"):
        load_checkpoint(tmp_path / "nowhere")


def test_nothing_is_unpickled(overfit: tuple[Path, object, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    out, _, _ = overfit

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("unpickling attempted")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)

    class RefusingUnpickler:
        def __init__(self, *args: object, **kwargs: object) -> None:
            raise AssertionError("unpickling attempted")

    monkeypatch.setattr(pickle, "Unpickler", RefusingUnpickler)
    monkeypatch.setattr(torch, "load", refuse)
    skill = SkillLibrary.from_directory(out).get("synthetic_all")
    assert skill.policy is not None
    for f in out.iterdir():
        if f.is_file():
            assert not f.read_bytes()[:2].startswith(b"\x80"), f"{f.name} looks like a pickle"
            assert f.suffix in {".json", ".safetensors", ".csv", ".png"}, f.name


def test_training_is_repeatable_and_resumes_exactly(episodes: Path, tmp_path: Path) -> None:
    cfg = preset("tiny")
    # with random-shift augmentation on: its offsets come from the saved generator too
    update = {"checkpoint_every": 6, "batch_size": 4, "shift_px": 2}
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update=update)})
    paths = episode_paths(episodes)
    segs = load_segments(paths, cfg.cameras, cfg.image_size, subtask="reach")
    fp = fingerprint(paths, "reach")

    def weights(d: Path) -> dict[str, torch.Tensor]:
        return load_checkpoint(d).model.state_dict()

    train(
        cfg,
        WindowDataset(segs, cfg.n_obs_steps, cfg.horizon),
        tmp_path / "a",
        steps=12,
        seed=5,
        progress=False,
        fingerprint=fp,
    )
    train(
        cfg,
        WindowDataset(segs, cfg.n_obs_steps, cfg.horizon),
        tmp_path / "b",
        steps=6,
        seed=5,
        progress=False,
        fingerprint=fp,
    )
    train(
        cfg,
        WindowDataset(segs, cfg.n_obs_steps, cfg.horizon),
        tmp_path / "b",
        steps=12,
        seed=5,
        resume=True,
        progress=False,
        fingerprint=fp,
    )
    wa, wb = weights(tmp_path / "a"), weights(tmp_path / "b")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    with pytest.raises(ValueError, match="fingerprint"):
        train(
            cfg,
            WindowDataset(segs, cfg.n_obs_steps, cfg.horizon),
            tmp_path / "b",
            steps=14,
            resume=True,
            fingerprint="other",
            progress=False,
        )


def test_half_precision_copy_loads_and_acts_alike(overfit: tuple[Path, object, Path], tmp_path: Path) -> None:
    import shutil

    from skills.pvedp.checkpoint import convert_weights

    src, _, ep = overfit
    d = tmp_path / "half"
    shutil.copytree(src, d)
    convert_weights(d, "float16")
    assert (d / "model.safetensors").stat().st_size < 0.6 * (src / "model.safetensors").stat().st_size
    full, half = load_checkpoint(src), load_checkpoint(d)
    assert all(p.dtype == torch.float32 for p in half.model.parameters())
    assert half.extra["weights_dtype"] == "float16"
    got_full, _ = _replay(PVEDPPolicy(full.model, full.normalizer, seed=1), ep, 8)
    got_half, _ = _replay(PVEDPPolicy(half.model, half.normalizer, seed=1), ep, 8)
    diff = np.abs(full.normalizer.normalize("action", got_full) - full.normalizer.normalize("action", got_half))
    assert float(diff[:, :14].max()) < 0.05
    with pytest.raises(ValueError, match="dtype"):
        convert_weights(d, "int8")


def test_bf16_training_through_the_trainer_keeps_fp32_weights_and_learns(episodes: Path, tmp_path: Path) -> None:
    """precision bf16 (autocast + channels-last) runs the real training loop; the saved weights are
    fp32 and the loss falls. Only where the CPU has bf16 matrix units: elsewhere torch's bf16
    convolutions fall back to a slow loop (about 12x slower than fp32; 2-3 min for this tiny
    run), ``train --precision bf16`` refuses to start, and test_pvedp_cli.py runs a bf16 step anyway."""
    from skills.pvedp.engine import cpu_has_bf16

    if not cpu_has_bf16():
        pytest.skip("this CPU has no bf16 matrix units: bf16 training is refused here")
    cfg = preset("tiny")
    cfg = cfg.model_copy(update={"train": cfg.train.model_copy(update={"precision": "bf16", "batch_size": 8})})
    paths = episode_paths(episodes)
    segs = load_segments(paths, cfg.cameras, cfg.image_size, subtask="reach")
    result = train(
        cfg, WindowDataset(segs, cfg.n_obs_steps, cfg.horizon), tmp_path / "bf16", steps=60, seed=1, progress=False
    )
    ckpt = load_checkpoint(tmp_path / "bf16")
    assert ckpt.model.cfg.train.precision == "bf16"
    assert all(p.dtype == torch.float32 for p in ckpt.model.parameters())
    assert result.final_loss < result.first_loss


def test_random_shift_moves_each_image_by_at_most_its_pad_and_keeps_the_content() -> None:
    """Every augmented image is its source translated by (dy, dx) in [-pad, pad] with edge
    replication; images in one batch get different offsets; pad 0 changes nothing."""
    pad = 3
    gen = torch.Generator().manual_seed(0)
    src = torch.rand(64, 1, 1, 3, 12, 16)
    out = random_shift(src, pad, gen)
    assert out.shape == src.shape
    padded = torch.nn.functional.pad(src.reshape(-1, 3, 12, 16), (pad,) * 4, mode="replicate")
    offsets = set()
    for i in range(src.shape[0]):
        hits = [
            (dy, dx)
            for dy in range(2 * pad + 1)
            for dx in range(2 * pad + 1)
            if torch.equal(out[i, 0, 0], padded[i, :, dy : dy + 12, dx : dx + 16])
        ]
        assert hits, f"image {i} is not a shifted copy of its source"
        offsets.add(hits[0])
    assert len(offsets) > 10
    assert torch.equal(random_shift(src, 0, gen), src)


def test_skill_json_inference_settings_set_the_executed_chunk_and_ddim_steps(
    overfit: tuple[Path, object, Path], tmp_path: Path
) -> None:
    """``n_action_steps`` / ``num_inference_steps`` in skill.json are deployment settings: the
    loaded policy executes that many actions per chunk and samples with that many DDIM steps."""
    import shutil

    from skills.pvedp.skill import load_skill

    src, _, ep = overfit
    d = tmp_path / "tuned"
    shutil.copytree(src, d)
    meta = json.loads((d / "skill.json").read_text())
    (d / "skill.json").write_text(json.dumps({**meta, "n_action_steps": 2, "num_inference_steps": 5}))
    policy = load_skill(d).policy
    assert isinstance(policy, PVEDPPolicy)
    assert policy.cfg.n_action_steps == 2 and len(policy.model.schedule.timesteps) == 5
    with EpisodeReader(ep) as r:
        policy.reset()
        for i in range(6):
            policy.act(observation_from(r, i))
    assert len(policy.chunk_ms) == 3  # a new chunk every 2 actions
    (d / "skill.json").write_text(json.dumps({**meta, "n_action_steps": 99}))
    with pytest.raises(ValueError, match="n_action_steps must be in"):
        load_skill(d)


def test_skill_json_noise_scale_zero_makes_every_chunk_deterministic(
    overfit: tuple[Path, object, Path], tmp_path: Path
) -> None:
    """``noise_scale: 0`` starts DDIM from the zero latent: policies seeded differently act
    identically (no mode jumps between chunks); the default samples, so they differ."""
    import shutil

    from skills.pvedp.skill import load_skill

    src, _, ep = overfit
    d = tmp_path / "calm"
    shutil.copytree(src, d)
    meta = json.loads((d / "skill.json").read_text())

    def first_actions(seed: int) -> np.ndarray:
        policy = load_skill(d, seed=seed).policy
        with EpisodeReader(ep) as r:
            policy.reset()
            return np.stack([policy.act(observation_from(r, i)).qpos for i in range(3)])

    assert not np.allclose(first_actions(1), first_actions(2))
    (d / "skill.json").write_text(json.dumps({**meta, "noise_scale": 0.0}))
    np.testing.assert_array_equal(first_actions(1), first_actions(2))
    (d / "skill.json").write_text(json.dumps({**meta, "noise_scale": 2.0}))
    with pytest.raises(ValueError, match="noise_scale must be in"):
        load_skill(d)
