"""The learned success checker: trained on subtask-split demonstrations, threshold calibrated on held-out episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from pvedp_support import observation_from, write_demo

from hardware.episodes import EpisodeReader
from skills.data import episode_paths, load_segments
from skills.learned_checker import (
    CheckerConfig,
    LearnedChecker,
    best_threshold,
    label_segments,
    split_groups,
    train_checker,
)

torch.set_num_threads(1)


def test_best_threshold_maximises_balanced_accuracy() -> None:
    scores = np.array([0.1, 0.2, 0.3, 0.8, 0.9])
    labels = np.array([0, 0, 0, 1, 1], dtype=np.float32)
    th, bacc = best_threshold(scores, labels)
    assert 0.3 < th < 0.8 and bacc == 1.0
    with pytest.raises(ValueError, match="both positives and negatives"):
        best_threshold(scores, np.ones(5, dtype=np.float32))


def test_learned_checker_separates_done_from_not_done(tmp_path: Path) -> None:
    for seed in range(4):
        write_demo(tmp_path / "eps", steps=40, seed=seed)
    paths = episode_paths(tmp_path / "eps")
    segs = load_segments(paths, ("cam_high",), (24, 32), subtask="reach")
    cfg = CheckerConfig(image_size=(24, 32), positive_frames=3, gap_frames=4, steps=120, batch_size=32, consecutive=1)
    frames = label_segments(segs, cfg)
    train, held = split_groups(frames, 0.25, seed=0)
    assert len(set(held.groups.tolist())) == 1 and len(set(train.groups.tolist())) == 3
    assert not set(held.groups.tolist()) & set(train.groups.tolist())
    checker, report = train_checker(train, held, cfg, seed=0)
    assert report.heldout_balanced_accuracy >= 0.95
    assert report.heldout_positives == 3 and report.heldout_negatives == 13  # 4 frames before the goal are unclear
    assert report.heldout_false_done == 0 and report.heldout_recall == 1.0
    held_episode = segs[int(held.groups[0])].episode
    held_path = next(p for p in paths if p.name == held_episode)
    with EpisodeReader(held_path) as r:
        checker.reset()
        assert checker.check(observation_from(r, 19)).done  # the last step of "reach": done
        checker.reset()
        early = checker.check(observation_from(r, 2))
        assert not early.done and early.score < checker.threshold
    loaded = LearnedChecker.load(checker.save(tmp_path / "checker", report))
    with EpisodeReader(held_path) as r:
        obs = observation_from(r, 19)
        assert loaded.check(obs).score == pytest.approx(checker.check(obs).score, abs=1e-6)
    (tmp_path / "checker" / "checker.safetensors").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        LearnedChecker.load(tmp_path / "checker")
