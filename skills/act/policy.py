"""ACTPolicy: a trained ACT network acting through ``skills.base.Policy``.

Two ways to turn chunks into one action per control step:

- temporal ensembling (the paper's default): a chunk is predicted at every step; the action for
  step t averages every stored chunk's entry for t, with weights exp(-m i) where i = 0 is the
  oldest prediction (so m > 0 favours older plans and smooths the motion; m = 0 is a plain mean);
- chunk execution: a chunk is predicted when the queue is empty and its first ``n_action_steps``
  actions are executed open-loop.

Frames go through ``skills.data.prepare_frame``, the function the training data went through.
"""

from __future__ import annotations

import collections
import logging
import time

import numpy as np
import torch
from numpy.typing import NDArray
from pydantic import BaseModel

from hardware.interface import Action, Observation
from skills.act.config import ACTConfig
from skills.act.model import ACTModel
from skills.base import Policy
from skills.normalize import MinMaxNormalizer

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


def ensemble_weights(count: int, m: float) -> FloatArray:
    """Normalised weights exp(-m i), i = 0 .. count - 1, i = 0 the oldest chunk."""
    w = np.exp(-m * np.arange(count, dtype=np.float64))
    out: FloatArray = w / w.sum()
    return out


class ACTPolicy(Policy):
    """ACT with temporal ensembling (``temporal_ensemble=True``) or chunk execution."""

    def __init__(
        self,
        model: ACTModel,
        normalizer: MinMaxNormalizer,
        *,
        device: str | torch.device = "cpu",
        num_threads: int | None = None,
        temporal_ensemble: bool | None = None,
        ensemble_m: float | None = None,
        n_action_steps: int | None = None,
    ) -> None:
        cfg: ACTConfig = model.cfg
        update: dict[str, object] = {}
        if temporal_ensemble is not None:
            update["temporal_ensemble"] = bool(temporal_ensemble)
        if ensemble_m is not None:
            if ensemble_m < 0:
                raise ValueError(f"ensemble_m must be >= 0, got {ensemble_m}")
            update["ensemble_m"] = float(ensemble_m)
        if n_action_steps is not None:
            if not 1 <= int(n_action_steps) <= cfg.chunk_size:
                raise ValueError(f"n_action_steps must be in [1, {cfg.chunk_size}], got {n_action_steps}")
            update["n_action_steps"] = int(n_action_steps)
        self.cfg = cfg.model_copy(update=update) if update else cfg
        self.device = torch.device(device)
        if num_threads is not None:
            torch.set_num_threads(int(num_threads))  # process-wide: torch has no per-module setting
        self.model = model.to(self.device).eval()
        self.normalizer = normalizer
        self._options = {
            "device": device,
            "temporal_ensemble": self.cfg.temporal_ensemble,
            "ensemble_m": self.cfg.ensemble_m,
            "n_action_steps": self.cfg.n_action_steps,
        }
        self._step = 0
        self._chunks: collections.deque[tuple[int, FloatArray]] = collections.deque(maxlen=self.cfg.chunk_size)
        """Temporal ensembling: (step it was predicted at, un-normalised chunk), oldest first."""
        self._queue: collections.deque[FloatArray] = collections.deque()
        self.chunk_ms: list[float] = []
        """Wall time of every chunk predicted since the last reset, ms."""

    def fresh(self) -> ACTPolicy:
        """A new policy sharing this one's network and normalisation (read-only at inference)."""
        return ACTPolicy(self.model, self.normalizer, **self._options)  # type: ignore[arg-type]

    # -- Policy interface ----------------------------------------------------------------------
    def reset(self, args: BaseModel | None = None) -> None:
        """Forget stored chunks and queued actions (ACT's inference is deterministic: z = 0)."""
        self._step = 0
        self._chunks.clear()
        self._queue.clear()
        self.chunk_ms.clear()

    def act(self, obs: Observation) -> Action:
        if self.cfg.temporal_ensemble:
            vec = self._ensembled(obs)
        else:
            if not self._queue:
                self._queue.extend(self.predict_chunk(obs)[: self.cfg.n_action_steps])
            vec = self._queue.popleft()
        self._step += 1
        return Action.from_vector(vec, self.cfg.robot)

    # -- inference -------------------------------------------------------------------------------
    def _ensembled(self, obs: Observation) -> FloatArray:
        t = self._step
        self._chunks.append((t, self.predict_chunk(obs)))
        rows = [chunk[t - t0] for t0, chunk in self._chunks if t - t0 < len(chunk)]  # oldest first
        weights = ensemble_weights(len(rows), self.cfg.ensemble_m)
        out: FloatArray = weights @ np.stack(rows)
        return out

    def inputs(self, obs: Observation) -> tuple[torch.Tensor, torch.Tensor]:
        """The network's inputs for one observation: normalised state (1, S), images (1, n_cams, 3, H, W)."""
        from skills.data import prepare_frame

        state = self.normalizer.normalize("state", obs.proprio(quat=self.cfg.quat)).astype(np.float32)
        imgs = []
        for cam in self.cfg.cameras:
            if cam not in obs.images:
                raise KeyError(
                    f"ACT policy needs camera {cam!r}; the observation has {sorted(obs.images)} "
                    f"(trained cameras: {list(self.cfg.cameras)})"
                )
            imgs.append(
                prepare_frame(np.asarray(obs.images[cam], dtype=np.uint8), self.cfg.image_size, self.cfg.crops.get(cam))
            )
        images = torch.from_numpy(np.stack(imgs)).movedim(-1, -3).float()[None]
        return torch.from_numpy(state)[None].to(self.device), images.to(self.device)

    @torch.inference_mode()
    def predict_chunk(self, obs: Observation) -> FloatArray:
        """The un-normalised chunk (chunk_size, action_dim) for one observation, latent z = 0."""
        t0 = time.perf_counter()
        state, images = self.inputs(obs)
        pred, _, _ = self.model(state, images)
        out = self.normalizer.unnormalize("action", pred[0].float().cpu().numpy().astype(np.float64))
        self.chunk_ms.append((time.perf_counter() - t0) * 1e3)
        return out
