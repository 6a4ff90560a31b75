"""The ACT policy family: a tiny ACT overfits one demonstration and replays it, checkpoints and
resumed training are exact, temporal ensembling and chunk execution do what they document, and
``robomatch train --policy act`` writes a skill directory that ``SkillLibrary`` loads."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from pvedp_support import observation_from, write_demo
from safetensors.torch import load_file

from hardware.episodes import EpisodeReader
from hardware.interface import Observation
from robomatch_bt.cli import main
from skills.act.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from skills.act.config import ACTConfig
from skills.act.family import configure
from skills.act.model import ACTModel, parameter_count
from skills.act.policy import ACTPolicy, ensemble_weights
from skills.act.train import train
from skills.data import WindowDataset, load_segments
from skills.families import get_family
from skills.library import SkillLibrary
from skills.normalize import MinMaxNormalizer

torch.set_num_threads(1)

OVERFIT_STEPS = 200


def _dataset(ep: Path, cfg: ACTConfig, subtask: str = "reach") -> WindowDataset:
    segments = load_segments([ep], cfg.cameras, cfg.image_size, subtask=subtask, quat=cfg.quat)
    return WindowDataset(segments, cfg.n_obs_steps, cfg.horizon)


def _tiny(**train: object) -> ACTConfig:
    cfg = configure("tiny")
    return cfg.model_copy(update={"train": cfg.train.model_copy(update=train)}) if train else cfg


def _replay(policy: ACTPolicy, ep: Path, subtask: str = "reach") -> tuple[np.ndarray, np.ndarray]:
    """The policy's actions along the demonstration's segment, and the demonstrated ones."""
    policy.reset()
    got, want = [], []
    with EpisodeReader(ep) as r:
        start, end = next((s, e) for n, s, e in r.segments(trainable=True) if n == subtask)
        for i in range(start, end):
            got.append(policy.act(observation_from(r, i)).vector())
            want.append(np.concatenate([r.action[i], r.base_action[i]]))
    return np.array(got), np.array(want)


@pytest.fixture(scope="module")
def overfit(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(episode, trained directory): tiny ACT trained on the 20-step ``reach`` segment of one demo."""
    d = tmp_path_factory.mktemp("act")
    ep = write_demo(d / "eps", steps=40, seed=0)
    cfg = _tiny(lr=2e-3, cosine=True)
    result = train(cfg, _dataset(ep, cfg), d / "out", steps=OVERFIT_STEPS, progress=False)
    assert result.final_loss < 0.1 * result.first_loss
    return ep, d / "out"


def test_presets_build_and_the_tiny_one_is_small() -> None:
    family = get_family("act")
    assert set(family.presets) == {"cpu-small", "cpu-crop", "paper", "tiny"}
    tiny = ACTModel(configure("tiny"))
    assert 100_000 < parameter_count(tiny) < 1_000_000
    paper = configure("paper")
    assert (paper.transformer.d_model, paper.transformer.enc_layers, paper.transformer.dec_layers) == (512, 4, 7)
    assert paper.chunk_size == 100 and paper.train.kl_weight == 10 and paper.backbone.stem_pool
    assert configure("cpu-small", {"cameras": ("cam_high",), "shift_px": 2}).train.shift_px == 2
    with pytest.raises(ValueError, match="does not take"):
        configure("tiny", {"fe_ema": False})


def test_a_tiny_act_overfits_one_demonstration_and_replays_it(overfit: tuple[Path, Path]) -> None:
    ep, out = overfit
    ckpt = load_checkpoint(out)
    for ensemble in (True, False):
        got, want = _replay(ACTPolicy(ckpt.model, ckpt.normalizer, temporal_ensemble=ensemble), ep)
        span = np.ptp(want, axis=0).max()  # about 1 rad of motion
        assert np.abs(got - want).max() < 0.05 * span, f"temporal_ensemble={ensemble}"
    curve = (out / "loss.csv").read_text().splitlines()
    assert curve[0] == "step,loss,l1,kl" and len(curve) == 1 + OVERFIT_STEPS // 10
    assert (out / "loss.png").is_file()


def test_a_checkpoint_round_trip_gives_identical_actions(overfit: tuple[Path, Path], tmp_path: Path) -> None:
    ep, out = overfit
    first = load_checkpoint(out)
    save_checkpoint(tmp_path, first.model, first.config, first.normalizer, first.data_fingerprint)
    again = load_checkpoint(tmp_path)
    a, _ = _replay(ACTPolicy(first.model, first.normalizer, temporal_ensemble=False), ep)
    b, _ = _replay(ACTPolicy(again.model, again.normalizer, temporal_ensemble=False), ep)
    np.testing.assert_array_equal(a, b)
    (tmp_path / "model.safetensors").write_bytes(b"not weights")
    with pytest.raises(CheckpointError, match="does not match the hash"):
        load_checkpoint(tmp_path)


def test_resumed_training_is_exactly_the_uninterrupted_run(tmp_path: Path) -> None:
    ep = write_demo(tmp_path / "eps", steps=30, seed=3)
    cfg = _tiny(batch_size=4, checkpoint_every=3, log_every=3)
    ds = _dataset(ep, cfg)
    train(cfg, ds, tmp_path / "straight", steps=6, seed=5, progress=False)
    train(cfg, ds, tmp_path / "resumed", steps=3, seed=5, progress=False)
    train(cfg, ds, tmp_path / "resumed", steps=6, seed=5, resume=True, progress=False)
    a = load_file(str(tmp_path / "straight" / "model.safetensors"))
    b = load_file(str(tmp_path / "resumed" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "straight" / "loss.csv").read_text() == (tmp_path / "resumed" / "loss.csv").read_text()
    other = cfg.model_copy(update={"chunk_size": 4, "n_action_steps": 4})
    with pytest.raises(ValueError, match="model config differs"):
        train(other, _dataset(ep, other), tmp_path / "resumed", steps=9, resume=True, progress=False)


class _ScriptedChunks(ACTPolicy):
    """Chunks whose entries say when they were predicted: chunk[k] = 0.1 * predicted_at + 0.01 * k."""

    def __init__(self, **options: object) -> None:
        cfg = configure("tiny")
        stats = {"state": np.zeros((2, cfg.state_dim)), "action": np.array([np.zeros(16), np.ones(16)])}
        super().__init__(ACTModel(cfg), MinMaxNormalizer.fit(stats), **options)  # type: ignore[arg-type]
        self.calls: list[int] = []

    def predict_chunk(self, obs: Observation) -> np.ndarray:
        self.calls.append(self._step)
        k = np.arange(self.cfg.chunk_size, dtype=np.float64)[:, None]
        return np.repeat(0.1 * self._step + 0.01 * k, 16, axis=1)


def test_hidden_state_entries_never_reach_the_network() -> None:
    """``--hide-state grippers`` (the copycat fix the grasps' recipe uses) hides the same entries
    from ACT as from PVE-DP: changing them changes no output, changing a seen joint does."""
    torch.manual_seed(0)
    cfg = configure("tiny", {"hidden_state": (6, 13)})
    model = ACTModel(cfg).eval()
    state = torch.rand(1, cfg.state_dim)
    images = torch.rand(1, len(cfg.cameras), 3, *cfg.image_size) * 255
    actions = torch.rand(1, cfg.chunk_size, cfg.action_dim)
    moved = state.clone()
    moved[0, [6, 13]] += 0.7
    with torch.no_grad():
        assert torch.equal(model(state, images)[0], model(moved, images)[0])
        assert torch.equal(model(state, images, actions)[1], model(moved, images, actions)[1])  # the CVAE's too
        seen = state.clone()
        seen[0, 0] += 0.7
        assert not torch.equal(model(state, images)[0], model(seen, images)[0])
    with pytest.raises(ValueError, match="outside the proprioception"):
        configure("tiny", {"hidden_state": (99,)})


def test_chunk_execution_runs_n_action_steps_of_each_chunk_open_loop() -> None:
    policy = _ScriptedChunks(temporal_ensemble=False, n_action_steps=3)
    obs: Observation = None  # type: ignore[assignment]  # the scripted chunks never look at it
    got = [policy.act(obs).qpos[0] for _ in range(7)]
    np.testing.assert_allclose(got, [0.0, 0.01, 0.02, 0.3, 0.31, 0.32, 0.6])
    assert policy.calls == [0, 3, 6]
    policy.reset()
    assert policy.act(obs).qpos[0] == 0.0 and policy.calls[-1] == 0


def test_temporal_ensembling_weights_older_chunks_by_exp_minus_m_i() -> None:
    m = 0.5  # a large m makes the weighting visible; the paper's default is 0.01
    policy = _ScriptedChunks(temporal_ensemble=True, ensemble_m=m)
    assert policy.cfg.chunk_size == 8
    obs: Observation = None  # type: ignore[assignment]
    for t in range(12):
        got = policy.act(obs).qpos[0]
        starts = np.arange(max(0, t - 7), t + 1)  # the chunks that cover step t, oldest first
        values = 0.1 * starts + 0.01 * (t - starts)
        w = np.exp(-m * np.arange(len(starts)))
        assert got == pytest.approx(float(w @ values / w.sum()), abs=1e-12)
    assert policy.calls == list(range(12))  # one chunk per step
    np.testing.assert_allclose(ensemble_weights(3, 0.0), [1 / 3] * 3)
    assert configure("paper").ensemble_m == 0.01 and configure("paper").temporal_ensemble


def test_robomatch_train_policy_act_writes_a_skill_the_library_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ep = write_demo(tmp_path / "eps", steps=30, seed=1)
    out = tmp_path / "skills" / "reach"
    base = ["train", "--policy", "act", "--config", "tiny", "--data", str(ep.parent), "--subtask", "reach"]
    rc = main([*base, "--out", str(out), "--steps", "3", "--batch-size", "4", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["steps"] == 3
    meta = json.loads((out / "skill.json").read_text())
    assert meta["kind"] == "act" and meta["subtask"] == "reach"
    assert json.loads((out / "checkpoint.json").read_text())["extra"]["step"] == 3
    skill = SkillLibrary.from_directory(tmp_path / "skills", device="cpu").get("reach")
    assert isinstance(skill.policy, ACTPolicy) and skill.policy.cfg.temporal_ensemble
    assert skill.spec.arms == meta["arms"] and skill.spec.subtask == "reach"
    with EpisodeReader(ep) as r:
        action = skill.policy.act(observation_from(r, 0))
    assert action.qpos.shape == (14,) and np.isfinite(action.vector()).all()
    meta["temporal_ensemble"] = False  # an inference setting chosen in skill.json
    (out / "skill.json").write_text(json.dumps(meta))
    again = SkillLibrary.from_directory(tmp_path / "skills").get("reach")
    assert isinstance(again.policy, ACTPolicy) and not again.policy.cfg.temporal_ensemble
    with pytest.raises(TypeError):
        SkillLibrary.from_directory(tmp_path / "skills", dropout=0.5)
    eager = SkillLibrary.from_directory(tmp_path / "skills", backend="openvino", background=True, seed=3)
    assert isinstance(eager.get("reach").policy, ACTPolicy)  # falls back to eager, like PVE-DP
    assert main([*base, "--out", str(tmp_path / "x"), "--no-fe-ema"]) == 2
    assert "ACT does not take" in capsys.readouterr().err
