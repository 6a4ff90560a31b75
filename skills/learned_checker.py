"""A learned success checker: a small image + proprioception classifier that says a subtask is done.

Trained on labelled frames: the states a skill's own rollouts visit (its failures are the
negatives a demonstration never shows), the expert's, and demonstration segments, each frame
labelled by the simulator's ground-truth predicate (``FrameRecorder``; ``label_segments`` for
demonstrations: the last ``positive_frames`` of a subtask segment are positives). Frames just
before a goal is reached are ambiguous and unused. The threshold is calibrated on held-out
rollouts so that no held-out failure ever says done (``consecutive`` frames in a row above it):
a checker that is unsure does not say done. A real robot has no simulator predicate to ask, so
this is what ends a learned skill there. Weights are safetensors, the rest JSON.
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

from hardware.atomic_file import write_json_atomic
from hardware.interface import Observation, RobotDims
from skills.base import Check, SuccessChecker
from skills.data import Segment, prepare_frame, resize_frame

log = logging.getLogger(__name__)

CHECKER_FORMAT = "learned-checker"
CHECKER_VERSION = 1


class CheckerConfig(BaseModel):
    """Sizes and training settings of a learned checker."""

    model_config = ConfigDict(extra="forbid")

    version: int = CHECKER_VERSION
    robot: RobotDims = RobotDims()
    """The robot's sizes (``RobotSpec.dims()``, RoboMatch by default): its proprioception's layout."""
    camera: str = "cam_high"
    image_size: tuple[int, int] = (48, 64)
    crop: tuple[float, float, float, float] | None = None
    """The region of ``camera`` it looks at (fractions: top, left, bottom, right), as a policy's crop."""
    other_cameras: tuple[str, ...] = ()
    """More cameras it looks at, each whole and through its own conv trunk: the wrist cameras show
    an object between the fingers that a small overhead view cannot tell from one just below them."""
    quat: bool = True
    widths: tuple[int, int, int] = (16, 32, 64)
    positive_frames: int = 5
    gap_frames: int = 10
    steps: int = 400
    batch_size: int = 64
    lr: float = 2e-3
    heldout_fraction: float = 0.25
    consecutive: int = 3
    """Frames in a row above the threshold before ``check`` says done (debounce)."""
    min_threshold: float = 0.5
    """The calibrated threshold is never below this probability."""
    min_done_frames: int = 3
    """Done stretches shorter than this are predicate flicker: left out of training and calibration."""
    hold_frames: int = 0
    """A rollout frame counts as done only once the ground truth has held this many frames in a
    row (0: the predicate alone). A grasp's predicate turns true the moment the object leaves the
    table; with ``hold_frames`` the checker says done once the lift is well under way, the state
    the next skill's demonstrations start from."""


def _trunk(widths: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    cin = 3
    for w in widths:
        layers += [nn.Conv2d(cin, w, 3, stride=2, padding=1), nn.GroupNorm(max(1, w // 8), w), nn.ReLU()]
        cin = w
    return nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())


class CheckerNet(nn.Module):
    """Per camera three strided conv layers + global pooling, an MLP on proprioception, one logit."""

    def __init__(self, cfg: CheckerConfig, state_dim: int) -> None:
        super().__init__()
        self.conv = _trunk(cfg.widths)
        self.others = nn.ModuleList(_trunk(cfg.widths) for _ in cfg.other_cameras)
        self.state = nn.Sequential(nn.Linear(state_dim, 32), nn.ReLU())
        self.head = nn.Linear(cfg.widths[-1] * (1 + len(cfg.other_cameras)) + 32, 1)

    def forward(self, images: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """images (B, H, W, 3 x cameras) uint8-valued, state (B, S) normalised -> logits (B,)."""
        x = images.movedim(-1, 1).float() * (2.0 / 255.0) - 1.0
        feats = [trunk(x[:, 3 * i : 3 * i + 3]) for i, trunk in enumerate([self.conv, *self.others])]
        out: torch.Tensor = self.head(torch.cat([*feats, self.state(state)], dim=-1)).squeeze(-1)
        return out


def checker_frame(obs: Observation, cfg: CheckerConfig) -> NDArray[np.uint8]:
    """What the checker sees of ``obs``: each of its cameras resized (the first cropped), stacked
    along the colour axis (H, W, 3 x cameras)."""
    frames = []
    for k, cam in enumerate((cfg.camera, *cfg.other_cameras)):
        img = obs.images.get(cam)
        if img is None:
            raise KeyError(f"the learned checker needs camera {cam!r}; the observation has {sorted(obs.images)}")
        frames.append(prepare_frame(np.asarray(img, dtype=np.uint8), cfg.image_size, cfg.crop if k == 0 else None))
    return frames[0] if len(frames) == 1 else np.concatenate(frames, axis=-1)


@dataclass
class CheckerReport:
    threshold: float
    heldout_balanced_accuracy: float
    heldout_positives: int
    heldout_negatives: int
    train_examples: int
    heldout_groups: int = 0
    """Held-out rollouts / episodes the threshold was calibrated on."""
    heldout_false_done: int = 0
    """Held-out rollouts in which a not-done stretch would have said done (0 by construction
    unless no threshold achieves it)."""
    heldout_recall: float = float("nan")
    """Held-out rollouts that reached the goal and in which the checker says done."""


@dataclass
class LabelledFrames:
    """Checker training data: frames as the checker sees them, proprioception, labels, and the
    rollout (group) each frame came from, in time order within a group."""

    images: NDArray[np.uint8]
    states: NDArray[np.float32]
    labels: NDArray[np.float32]
    groups: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.labels)

    @classmethod
    def concat(cls, parts: list[LabelledFrames]) -> LabelledFrames:
        """One set from several; group ids are renumbered so that groups stay distinct."""
        parts = [p for p in parts if len(p)]
        if not parts:
            raise ValueError("no labelled frames")
        offset, groups = 0, []
        for p in parts:
            groups.append(p.groups + offset)
            offset += int(p.groups.max()) + 1
        return cls(
            np.concatenate([p.images for p in parts]),
            np.concatenate([p.states for p in parts]),
            np.concatenate([p.labels for p in parts]),
            np.concatenate(groups),
        )

    def subset(self, mask: NDArray[np.bool_]) -> LabelledFrames:
        return LabelledFrames(self.images[mask], self.states[mask], self.labels[mask], self.groups[mask])

    def save(self, path: str | Path) -> Path:
        """An .npz of plain arrays (read back without unpickling)."""
        p = Path(path)
        np.savez_compressed(p, images=self.images, states=self.states, labels=self.labels, groups=self.groups)
        return p

    @classmethod
    def load(cls, path: str | Path) -> LabelledFrames:
        with np.load(Path(path), allow_pickle=False) as z:
            return cls(
                z["images"],
                z["states"].astype(np.float32),
                z["labels"].astype(np.float32),
                z["groups"].astype(np.int64),
            )


class FrameRecorder:
    """Collects labelled frames from live observations (rollouts in simulation)."""

    def __init__(self, cfg: CheckerConfig) -> None:
        self.cfg = cfg
        self._images: list[NDArray[np.uint8]] = []
        self._states: list[NDArray[np.float32]] = []
        self._labels: list[float] = []
        self._groups: list[int] = []

    def add(self, group: int, obs: Observation, done: bool) -> None:
        self._images.append(checker_frame(obs, self.cfg))
        self._states.append(obs.proprio(quat=self.cfg.quat).astype(np.float32))
        self._labels.append(1.0 if done else 0.0)
        self._groups.append(int(group))

    def frames(self) -> LabelledFrames:
        if not self._labels:
            raise ValueError("no frames were recorded")
        return LabelledFrames(
            np.stack(self._images),
            np.stack(self._states),
            np.asarray(self._labels, dtype=np.float32),
            np.asarray(self._groups, dtype=np.int64),
        )


def label_segments(segments: list[Segment], cfg: CheckerConfig, camera_index: int = 0) -> LabelledFrames:
    """Labelled frames of demonstration ``segments``: the last ``positive_frames`` of each are
    done, the rest not done (frames are already cropped and resized to the policy's input)."""
    imgs, states, labels, groups = [], [], [], []
    for g, seg in enumerate(segments):
        n = len(seg)
        pos_start = max(0, n - cfg.positive_frames)
        for i in range(n):
            imgs.append(resize_frame(seg.images[i, camera_index], cfg.image_size))
            states.append(seg.state[i])
            labels.append(1.0 if i >= pos_start else 0.0)
            groups.append(g)
    if not labels:
        raise ValueError("no labelled frames: the segments are empty")
    return LabelledFrames(
        np.stack(imgs),
        np.stack(states).astype(np.float32),
        np.asarray(labels, dtype=np.float32),
        np.asarray(groups, dtype=np.int64),
    )


def held_labels(labels: NDArray[np.float32], groups: NDArray[np.int64], hold: int) -> NDArray[np.float32]:
    """Labels that are done only where the original label has been done for ``hold`` frames in a
    row within its group (frames of a group are in time order)."""
    if hold <= 1:
        return labels
    out = np.zeros_like(labels)
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        run = 0
        for i in idx:
            run = run + 1 if labels[i] > 0.5 else 0
            out[i] = 1.0 if run >= hold else 0.0
    return out


def ambiguous(labels: NDArray[np.float32], groups: NDArray[np.int64], gap: int, min_run: int = 1) -> NDArray[np.bool_]:
    """Not-done frames less than ``gap`` steps from a done frame of the same group: just before the
    goal it is all but reached, and just after it contacts flicker (a finger loses and regains
    touch) while the scene looks the same; likewise done stretches shorter than ``min_run`` (the
    predicate flickering on). Such frames teach nothing and must not set the threshold."""
    out = np.zeros(len(labels), dtype=bool)
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        pos = labels[idx] > 0.5
        where = np.flatnonzero(pos)
        if len(where) == 0:
            continue
        k = np.arange(len(idx))
        # distance from every frame to the nearest done frame of its group
        nearest = np.abs(k[:, None] - where[None, :]).min(axis=1)
        amb = (~pos) & (nearest <= gap)
        # a done stretch shorter than ``min_run`` is a flicker of the predicate, not a reached goal
        edges = np.flatnonzero(np.diff(np.concatenate([[0], pos.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            if b - a < min_run:
                amb[a:b] = True
        out[idx] = amb
    return out


def _max_run_scores(scores: NDArray[np.float64], run: int) -> NDArray[np.float64]:
    """For each window of ``run`` consecutive frames, its minimum: a streak of ``run`` frames all
    at or above t exists iff some window minimum is >= t."""
    if len(scores) < run:
        return np.asarray([], dtype=np.float64)
    windows = np.lib.stride_tricks.sliding_window_view(scores, run)
    mins: NDArray[np.float64] = windows.min(axis=1)
    return mins


def calibrate_threshold(
    scores: NDArray[np.float64],
    labels: NDArray[np.float32],
    groups: NDArray[np.int64],
    consecutive: int,
    min_threshold: float = 0.5,
) -> tuple[float, int, float]:
    """The lowest threshold (>= ``min_threshold``) at which no not-done stretch of any held-out
    group holds ``consecutive`` frames in a row above it. Returns (threshold, groups that would
    still say done falsely, recall over groups that reached the goal)."""
    neg_peaks, pos_peaks = [], []
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        lab = labels[idx] > 0.5
        sc = scores[idx]
        # split the group into stretches of equal label; a streak never spans a label change
        cuts = np.flatnonzero(np.diff(lab.astype(np.int8))) + 1
        neg_peak, pos_peak = -np.inf, -np.inf
        for part, part_lab in zip(np.split(sc, cuts), np.split(lab, cuts), strict=True):
            mins = _max_run_scores(part, consecutive)
            if len(mins) == 0:
                continue
            if part_lab[0]:
                pos_peak = max(pos_peak, float(mins.max()))
            else:
                neg_peak = max(neg_peak, float(mins.max()))
        neg_peaks.append(neg_peak)
        if lab.any():
            pos_peaks.append(pos_peak)
    threshold = max(min_threshold, max(neg_peaks, default=-np.inf) + 1e-4)
    false_done = 0
    if threshold > 1.0:  # some failure looks certain: no threshold separates them
        threshold = 1.0
        false_done = sum(1 for p in neg_peaks if p >= threshold)
    recall = float(np.mean([p >= threshold for p in pos_peaks])) if pos_peaks else float("nan")
    return float(threshold), false_done, recall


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

    def fresh(self) -> LearnedChecker:
        """A new checker (its own streak) sharing this one's network."""
        twin = LearnedChecker(self.net, self.cfg, self.threshold, self.state_lo, self.state_lo + 2 * self.state_half)
        return twin

    def _norm(self, state: NDArray[Any]) -> NDArray[np.float32]:
        out: NDArray[np.float32] = ((state - self.state_lo) / self.state_half - 1.0).astype(np.float32)
        return out

    @torch.inference_mode()
    def scores(self, images: NDArray[np.uint8], states: NDArray[Any]) -> NDArray[np.float64]:
        """Probabilities for a batch of (already resized) frames and raw proprioception."""
        logits = self.net(torch.from_numpy(np.ascontiguousarray(images)), torch.from_numpy(self._norm(states)))
        return torch.sigmoid(logits).double().numpy()

    def check(self, obs: Observation) -> Check:
        img = checker_frame(obs, self.cfg)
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
        write_json_atomic(d / "checker.json", meta)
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


def split_groups(
    frames: LabelledFrames, heldout_fraction: float, seed: int = 0
) -> tuple[LabelledFrames, LabelledFrames]:
    """Hold out whole groups (rollouts or episodes; never frames of a training group)."""
    ids = np.unique(frames.groups)
    if len(ids) < 2:
        raise ValueError(f"calibrating on held-out rollouts needs >= 2 rollouts or episodes, got {len(ids)}")
    rng = np.random.default_rng(seed)
    n_hold = min(len(ids) - 1, max(1, round(heldout_fraction * len(ids))))
    hold = np.isin(frames.groups, rng.choice(ids, n_hold, replace=False))
    return frames.subset(~hold), frames.subset(hold)


def train_checker(
    train: LabelledFrames,
    heldout: LabelledFrames,
    cfg: CheckerConfig,
    seed: int = 0,
) -> tuple[LearnedChecker, CheckerReport]:
    """Fit the classifier on ``train`` and calibrate its threshold on ``heldout`` (see the module docstring)."""
    if train.states.shape[1] != cfg.robot.state_dim(cfg.quat):
        raise ValueError(
            f"frames carry {train.states.shape[1]}-D proprioception but the checker config (quat={cfg.quat}, "
            f"robot {cfg.robot}) expects {cfg.robot.state_dim(cfg.quat)}: record them with the same quat setting "
            "on the robot the config names"
        )
    keep = ~ambiguous(train.labels, train.groups, cfg.gap_frames, cfg.min_done_frames)
    imgs, states, labels = train.images[keep], train.states[keep], train.labels[keep]
    lo, hi = states.min(axis=0), states.max(axis=0)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    net = CheckerNet(cfg, states.shape[1])
    checker = LearnedChecker(net, cfg, 0.5, lo, hi)
    norm_states = checker._norm(states)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    pos_idx, neg_idx = np.flatnonzero(labels > 0.5), np.flatnonzero(labels <= 0.5)
    if len(pos_idx) == 0 or len(neg_idx) == 0:
        raise ValueError("the training frames hold no done or no not-done examples; record more rollouts")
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
    scores = np.concatenate(
        [checker.scores(heldout.images[i : i + 512], heldout.states[i : i + 512]) for i in range(0, len(heldout), 512)]
    )
    unclear = ambiguous(heldout.labels, heldout.groups, cfg.gap_frames, cfg.min_done_frames)
    clear_scores, clear_labels = scores[~unclear], heldout.labels[~unclear]
    _, bacc = best_threshold(clear_scores, clear_labels)
    threshold, false_done, recall = calibrate_threshold(
        clear_scores, clear_labels, heldout.groups[~unclear], cfg.consecutive, cfg.min_threshold
    )
    checker.threshold = threshold
    report = CheckerReport(
        threshold,
        bacc,
        int(clear_labels.sum()),
        int((clear_labels <= 0.5).sum()),
        int(len(labels)),
        int(len(np.unique(heldout.groups))),
        false_done,
        recall,
    )
    log.info(
        "learned checker: threshold %.3f (held-out balanced accuracy %.3f, recall %.2f, false done %d)",
        threshold,
        bacc,
        recall,
        false_done,
    )
    return checker, report
