"""A learned success checker: a small image + proprioception classifier that says a subtask is done.

Trained from the same subtask-split demonstrations as the policy: in each segment the last
``positive_frames`` steps (the subtask has just been achieved) are positives and every step at
least ``gap_frames`` before them is a negative; the frames in between are ambiguous and unused.
The decision threshold is chosen on held-out episodes (maximum balanced accuracy), because a
real robot has no simulator predicate to ask. Weights are safetensors, the rest JSON.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict
from safetensors.torch import load_file, save_file
from torch import nn

from hardware.interface import Observation
from skills.base import Check, SuccessChecker
from skills.data import Segment, resize_frame

log = logging.getLogger(__name__)

CHECKER_FORMAT = "learned-checker"
CHECKER_VERSION = 1


class CheckerConfig(BaseModel):
    """Sizes and training settings of a learned checker."""

    model_config = ConfigDict(extra="forbid")

    version: int = CHECKER_VERSION
    camera: str = "cam_high"
    image_size: tuple[int, int] = (48, 64)
    quat: bool = True
    widths: tuple[int, int, int] = (16, 32, 64)
    positive_frames: int = 5
    gap_frames: int = 10
    steps: int = 400
    batch_size: int = 64
    lr: float = 2e-3
    heldout_fraction: float = 0.25
    consecutive: int = 1
    """Frames in a row above the threshold before ``check`` says done (debounce)."""


class CheckerNet(nn.Module):
    """Three strided conv layers + global pooling on the image, an MLP on proprioception, one logit."""

    def __init__(self, cfg: CheckerConfig, state_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = 3
        for w in cfg.widths:
            layers += [nn.Conv2d(cin, w, 3, stride=2, padding=1), nn.GroupNorm(max(1, w // 8), w), nn.ReLU()]
            cin = w
        self.conv = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.state = nn.Sequential(nn.Linear(state_dim, 32), nn.ReLU())
        self.head = nn.Linear(cin + 32, 1)

    def forward(self, images: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """images (B, H, W, 3) uint8-valued, state (B, S) normalised -> logits (B,)."""
        x = images.movedim(-1, 1).float() * (2.0 / 255.0) - 1.0
        out: torch.Tensor = self.head(torch.cat([self.conv(x), self.state(state)], dim=-1)).squeeze(-1)
        return out


@dataclass
class CheckerReport:
    threshold: float
    heldout_balanced_accuracy: float
    heldout_positives: int
    heldout_negatives: int
    train_examples: int


def label_segments(
    segments: list[Segment], cfg: CheckerConfig, camera_index: int = 0
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.float32]]:
    """(images, states, labels) of the labelled frames of ``segments``."""
    imgs, states, labels = [], [], []
    for seg in segments:
        n = len(seg)
        pos_start = max(0, n - cfg.positive_frames)
        neg_end = max(0, pos_start - cfg.gap_frames)
        for i in list(range(neg_end)) + list(range(pos_start, n)):
            imgs.append(resize_frame(seg.images[i, camera_index], cfg.image_size))
            states.append(seg.state[i])
            labels.append(1.0 if i >= pos_start else 0.0)
    if not labels:
        raise ValueError("no labelled frames: the segments are empty")
    return np.stack(imgs), np.stack(states).astype(np.float32), np.asarray(labels, dtype=np.float32)


def best_threshold(scores: NDArray[np.float64], labels: NDArray[np.float32]) -> tuple[float, float]:
    """The threshold with the highest balanced accuracy (midpoint between neighbouring scores)."""
    pos, neg = scores[labels > 0.5], scores[labels <= 0.5]
    if len(pos) == 0 or len(neg) == 0:
        raise ValueError("held-out frames need both positives and negatives to choose a threshold")
    cand = np.unique(scores)
    mids = np.concatenate([[cand[0] - 1e-6], (cand[1:] + cand[:-1]) / 2, [cand[-1] + 1e-6]])
    best = (0.5, -1.0)
    for th in mids:
        bacc = 0.5 * (float(np.mean(pos >= th)) + float(np.mean(neg < th)))
        if bacc > best[1]:
            best = (float(th), bacc)
    return best


class LearnedChecker(SuccessChecker):
    """``check``: done when the classifier's probability reaches the threshold (``consecutive`` times)."""

    def __init__(
        self, net: CheckerNet, cfg: CheckerConfig, threshold: float, state_lo: NDArray[Any], state_hi: NDArray[Any]
    ) -> None:
        self.net = net.eval()
        self.cfg = cfg
        self.threshold = float(threshold)
        self.state_lo = np.asarray(state_lo, dtype=np.float32)
        half = (np.asarray(state_hi, dtype=np.float32) - self.state_lo) / 2
        self.state_half = np.where(half < 1e-4, 1.0, half).astype(np.float32)
        self._streak = 0

    def reset(self, args: BaseModel | None = None) -> None:
        self._streak = 0

    def _norm(self, state: NDArray[Any]) -> NDArray[np.float32]:
        out: NDArray[np.float32] = ((state - self.state_lo) / self.state_half - 1.0).astype(np.float32)
        return out

    @torch.inference_mode()
    def scores(self, images: NDArray[np.uint8], states: NDArray[Any]) -> NDArray[np.float64]:
        """Probabilities for a batch of (already resized) frames and raw proprioception."""
        logits = self.net(torch.from_numpy(np.ascontiguousarray(images)), torch.from_numpy(self._norm(states)))
        return torch.sigmoid(logits).double().numpy()

    def check(self, obs: Observation) -> Check:
        cam = self.cfg.camera
        if cam not in obs.images:
            raise KeyError(f"the learned checker needs camera {cam!r}; the observation has {sorted(obs.images)}")
        img = resize_frame(np.asarray(obs.images[cam], dtype=np.uint8), self.cfg.image_size)
        score = float(self.scores(img[None], obs.proprio(quat=self.cfg.quat)[None])[0])
        self._streak = self._streak + 1 if score >= self.threshold else 0
        done = self._streak >= self.cfg.consecutive
        return Check(done, score, f"learned checker p={score:.2f} (threshold {self.threshold:.2f})")

    # -- persistence -------------------------------------------------------------------------
    def save(self, directory: str | Path, report: CheckerReport | None = None) -> Path:
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        save_file({k: v.contiguous() for k, v in self.net.state_dict().items()}, str(d / "checker.safetensors"))
        meta = {
            "format": CHECKER_FORMAT,
            "format_version": CHECKER_VERSION,
            "config": self.cfg.model_dump(mode="json"),
            "threshold": self.threshold,
            "state_min": self.state_lo.tolist(),
            "state_max": (self.state_lo + 2 * self.state_half).tolist(),
            "report": report.__dict__ if report else None,
        }
        (d / "checker.json").write_text(json.dumps(meta, indent=1))
        return d

    @classmethod
    def load(cls, directory: str | Path) -> LearnedChecker:
        d = Path(directory)
        try:
            meta = json.loads((d / "checker.json").read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{d / 'checker.json'}: not a readable learned-checker file ({exc})") from exc
        if meta.get("format") != CHECKER_FORMAT or meta.get("format_version") != CHECKER_VERSION:
            raise ValueError(
                f"{d}: expected {CHECKER_FORMAT} v{CHECKER_VERSION}, got {meta.get('format')} v{meta.get('format_version')}"
            )
        cfg = CheckerConfig.model_validate(meta["config"])
        lo = np.asarray(meta["state_min"], dtype=np.float32)
        net = CheckerNet(cfg, len(lo))
        try:
            net.load_state_dict(load_file(str(d / "checker.safetensors")), strict=True)
        except Exception as exc:
            raise ValueError(
                f"{d / 'checker.safetensors'} is corrupt or does not fit {d / 'checker.json'}: {exc}"
            ) from exc
        return cls(net, cfg, float(meta["threshold"]), lo, np.asarray(meta["state_max"], dtype=np.float32))


def train_checker(
    train_segments: list[Segment],
    heldout_segments: list[Segment],
    cfg: CheckerConfig,
    camera_index: int = 0,
    seed: int = 0,
) -> tuple[LearnedChecker, CheckerReport]:
    """Fit the classifier on ``train_segments`` and choose its threshold on ``heldout_segments``."""
    imgs, states, labels = label_segments(train_segments, cfg, camera_index)
    if states.shape[1] != 14 + (8 if cfg.quat else 0):
        raise ValueError(
            f"segments carry {states.shape[1]}-D proprioception but the checker config has quat={cfg.quat}; "
            "load the segments with the same quat setting"
        )
    lo, hi = states.min(axis=0), states.max(axis=0)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = CheckerNet(cfg, states.shape[1])
    checker = LearnedChecker(net, cfg, 0.5, lo, hi)
    norm_states = checker._norm(states)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    pos_idx, neg_idx = np.flatnonzero(labels > 0.5), np.flatnonzero(labels <= 0.5)
    if len(pos_idx) == 0 or len(neg_idx) == 0:
        raise ValueError("the training segments gave no positives or no negatives; segments may be too short")
    net.train()
    loss_fn = nn.BCEWithLogitsLoss()
    for _ in range(cfg.steps):
        half = cfg.batch_size // 2  # balanced batches: positives are rare
        idx = np.concatenate([rng.choice(pos_idx, half), rng.choice(neg_idx, cfg.batch_size - half)])
        logits = net(torch.from_numpy(imgs[idx]), torch.from_numpy(norm_states[idx]))
        loss = loss_fn(logits, torch.from_numpy(labels[idx]))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    net.eval()
    h_imgs, h_states, h_labels = label_segments(heldout_segments, cfg, camera_index)
    threshold, bacc = best_threshold(checker.scores(h_imgs, h_states), h_labels)
    checker.threshold = threshold
    report = CheckerReport(threshold, bacc, int(h_labels.sum()), int((h_labels <= 0.5).sum()), len(labels))
    log.info("learned checker: threshold %.3f, held-out balanced accuracy %.3f", threshold, bacc)
    return checker, report


def split_by_episode(
    segments: list[Segment], heldout_fraction: float, seed: int = 0
) -> tuple[list[Segment], list[Segment]]:
    """Hold out whole episodes (never frames of a training episode) for threshold selection."""
    episodes = sorted({s.episode for s in segments})
    if len(episodes) < 2:
        raise ValueError(f"choosing a threshold on held-out episodes needs >= 2 episodes, got {len(episodes)}")
    rng = np.random.default_rng(seed)
    n_hold = min(len(episodes) - 1, max(1, round(heldout_fraction * len(episodes))))
    hold = set(rng.choice(episodes, n_hold, replace=False).tolist())
    return [s for s in segments if s.episode not in hold], [s for s in segments if s.episode in hold]
