"""PVEDPPolicy: a trained PVE-DP network acting through ``skills.base.Policy``.

Each ``act`` records the observation (proprioception, resized frames) in a history of
``n_obs_steps``; when the action queue is empty it samples a chunk (encode the frames that are
not yet encoded, run the DDIM loop) and queues ``n_action_steps`` actions from the chunk's
current step on.

With ``background=True`` the next chunk is computed in a worker thread while the current one
executes: it starts when ``prefetch_lead`` actions remain, from the observation of that step,
and its actions are taken ``prefetch_lead + 1`` steps further along the chunk so that they line
up in time with when they run. A robot at 50 Hz then never waits as long as one chunk takes
less than ``prefetch_lead + 1`` control periods; the price is a plan that is that many steps
older than the newest observation.

Encoding is pipelined: a frame that the next chunk will read as an *older* observation step is
encoded in the worker thread as soon as it arrives, while the robot steps on, so a chunk encodes
only its newest frame (with ``n_obs_steps`` 2, half the encoding work leaves the chunk's path).

Images are read only from the observations a chunk will use (the last ``n_obs_steps`` before
it; in lockstep the schedule is exact): the other steps cost no crop or resize, and a simulator
rendering lazily (``SimRobot(lazy_images=True)``) renders nothing for them. In real time
(``never_wait``), where a late chunk moves the schedule, every step's images are read.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Iterable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import torch
from numpy.typing import NDArray
from pydantic import BaseModel

from hardware.interface import Action, Observation
from skills.base import Policy
from skills.normalize import MinMaxNormalizer
from skills.pvedp.config import PVEDPConfig
from skills.pvedp.engine import Engine, make_engine
from skills.pvedp.model import PVEDPModel

log = logging.getLogger(__name__)


class _Frame:
    """One observation step as the network sees it; its features are computed at most once."""

    __slots__ = ("encoding", "features", "images", "source", "state")

    def __init__(self, state: NDArray[np.float32], source: Mapping[str, NDArray[np.uint8]]) -> None:
        self.state = state
        self.source: Mapping[str, NDArray[np.uint8]] | None = source
        """The observation's images, until they are read into ``images``."""
        self.images: NDArray[np.uint8] | None = None
        """(n_cams, H, W, 3) the policy's cameras, cropped and resized (read when a chunk needs them)."""
        self.features: torch.Tensor | None = None
        self.encoding: Future[None] | None = None
        """Set while the worker thread encodes this frame ahead of its chunk."""


class PVEDPPolicy(Policy):
    """Chunked diffusion policy with an action queue, optional prefetching, on an inference engine
    (``backend``: eager torch, OpenVINO or torch.compile; see ``skills.pvedp.engine``)."""

    def __init__(
        self,
        model: PVEDPModel,
        normalizer: MinMaxNormalizer,
        *,
        device: str | torch.device = "cpu",
        num_threads: int | None = None,
        compile: bool = False,
        backend: str = "eager",
        precision: str = "auto",
        background: bool = False,
        prefetch_lead: int | None = None,
        never_wait: bool = False,
        num_inference_steps: int | None = None,
        n_action_steps: int | None = None,
        noise_scale: float = 1.0,
        seed: int = 0,
    ) -> None:
        self.cfg: PVEDPConfig = model.cfg
        if not 0.0 <= float(noise_scale) <= 1.0:
            raise ValueError(f"noise_scale must be in [0, 1], got {noise_scale}")
        self.noise_scale = float(noise_scale)
        """Scale of DDIM's starting noise: 1 samples the learned action distribution; 0 starts
        every chunk from the zero latent (deterministic DDIM), so consecutive chunks do not jump
        between modes (measured on handover_cube: a fresh sample per chunk shook the cube out
        of the grip)."""
        if n_action_steps is not None:
            # how much of each chunk is executed before the next is predicted: an inference
            # setting (receding horizon), not part of the trained network
            limit = model.cfg.horizon - model.cfg.n_obs_steps + 1
            if not 1 <= int(n_action_steps) <= limit:
                raise ValueError(
                    f"n_action_steps must be in [1, {limit}] for horizon {model.cfg.horizon}, got {n_action_steps}"
                )
            self.cfg = model.cfg.model_copy(update={"n_action_steps": int(n_action_steps)})
        self.device = torch.device(device)
        if num_threads is not None:
            torch.set_num_threads(int(num_threads))  # process-wide: torch has no per-module setting
        self.model = model.to(self.device).eval()
        self.normalizer = normalizer
        if num_inference_steps is not None:
            self.model.schedule.set_inference_steps(num_inference_steps)
        self.engine: Engine = make_engine(
            self.model,
            "compile" if compile else backend,
            precision=precision,
            threads=num_threads,  # type: ignore[arg-type]
        )
        cfg = self.cfg
        room = cfg.horizon - cfg.n_obs_steps - cfg.n_action_steps
        lead = cfg.n_action_steps // 2 if prefetch_lead is None else int(prefetch_lead)
        if background and not 0 <= lead <= max(room, 0):
            raise ValueError(
                f"prefetch_lead {lead} must be in [0, {max(room, 0)}] for horizon {cfg.horizon}, "
                f"n_obs_steps {cfg.n_obs_steps}, n_action_steps {cfg.n_action_steps}"
            )
        self.background = background or never_wait
        self.prefetch_lead = lead
        self.never_wait = never_wait
        """Real time: ``act`` never blocks on a chunk. Until one is ready (the first of an episode,
        or one that is late) the arms hold the last command and the base stops; when it arrives,
        the actions whose time has passed are skipped. Off in lockstep simulation, where waiting
        keeps a seed's rollout deterministic."""
        self.held_steps = 0
        """Steps ``act`` answered with a hold because no chunk was ready (``never_wait``)."""
        self._late = 0
        self._last: NDArray[np.float64] | None = None
        self.seed = seed
        self._history: collections.deque[_Frame] = collections.deque(maxlen=cfg.n_obs_steps)
        self._queue: collections.deque[NDArray[np.float64]] = collections.deque()
        self._pool: ThreadPoolExecutor | None = None
        self._pending: Future[NDArray[np.float64]] | None = None
        self._lock = threading.Lock()
        self._gen = torch.Generator(device=self.device)
        self.chunk_ms: list[float] = []
        """Wall time of every chunk computed since the last reset (encoding + DDIM), ms."""
        self.wait_ms: list[float] = []
        """How long ``act`` blocked on a chunk, per chunk (0 when prefetching hid it)."""
        self.encode_ms: list[float] = []
        """Per chunk, the part of ``chunk_ms`` spent encoding frames (pipelining keeps it to the newest)."""
        self._options = {
            "device": device,
            "background": background,
            "prefetch_lead": prefetch_lead,
            "never_wait": never_wait,
            "num_inference_steps": num_inference_steps,
            "n_action_steps": n_action_steps,
            "noise_scale": noise_scale,
            "seed": seed,
        }
        self.reset_seed(seed)

    def fresh(self) -> PVEDPPolicy:
        """A new policy sharing this one's network and normalisation (read-only at inference)."""
        twin = PVEDPPolicy(self.model, self.normalizer, **self._options)  # type: ignore[arg-type]
        twin.engine = self.engine  # share the compiled engine too
        return twin

    # -- Policy interface ----------------------------------------------------------------------
    def reset(self, args: BaseModel | None = None) -> None:
        """Forget history and queued actions; reseed, so a reset policy repeats its actions."""
        self._drop_pending()
        self._history.clear()
        self._queue.clear()
        self.chunk_ms.clear()
        self.wait_ms.clear()
        self.encode_ms.clear()
        self.held_steps, self._late, self._last = 0, 0, None
        self.reset_seed(self.seed)

    def act(self, obs: Observation) -> Action:
        frame = self._frame(obs)
        if self.never_wait:  # a late chunk moves the schedule: any step may be read, read it while current
            self._read_images((frame,))
        self._history.append(frame)
        while len(self._history) < self.cfg.n_obs_steps:
            self._history.appendleft(self._history[0])  # the first step is repeated, as in training
        if not self._queue:
            if self.never_wait and (self._pending is None or not self._pending.done()):
                return self._hold(obs)
            t0 = time.perf_counter()
            if self._pending is not None:
                actions = self._pending.result()
                self._pending = None
            else:
                actions = self._compute(list(self._history), offset=0)  # reads the images itself
            self.wait_ms.append((time.perf_counter() - t0) * 1e3)
            skip, self._late = min(self._late, len(actions) - 1), 0  # their time has passed
            self._queue.extend(actions[skip:])
        vec = self._last = self._queue.popleft()
        if self.background and self._pending is None and len(self._queue) <= self.prefetch_lead:
            # its first action is the one due when the queue runs out
            self._read_images(self._history)
            self._pending = self._worker().submit(self._compute, list(self._history), len(self._queue) + 1)
        elif 1 <= self._steps_to_next_chunk() <= self.cfg.n_obs_steps - 1:  # an older step of the next chunk
            self._read_images((frame,))
            if frame.features is None:
                frame.encoding = self._worker().submit(self._encode_ahead, frame)
        return Action.from_vector(vec, self.cfg.robot)

    def close(self) -> None:
        self._drop_pending()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    # -- pipelining --------------------------------------------------------------------------------
    def _worker(self) -> ThreadPoolExecutor:
        """The one worker thread: encodes ahead and prefetches chunks, in the order submitted."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="pvedp-prefetch")
        return self._pool

    def _hold(self, obs: Observation) -> Action:
        """No chunk ready: hold the last command (at first, where the arms are) with the base stopped,
        and have a chunk computed from now on if none is on its way."""
        if self._pending is None:
            self._read_images(self._history)
            self._pending = self._worker().submit(self._compute, list(self._history), 0)
        self._late += 1
        self.held_steps += 1
        robot = self.cfg.robot
        vec = np.zeros(robot.action_dim)
        vec[: robot.n_joints] = self._last[: robot.n_joints] if self._last is not None else obs.qpos
        self._last = vec  # the pose held stays the one it started at
        return Action.from_vector(vec, robot)

    def _steps_to_next_chunk(self) -> int:
        """After this step's action: in how many ``act`` calls the next chunk reads its history."""
        queued, lead, n_act = len(self._queue), self.prefetch_lead, self.cfg.n_action_steps
        if not self.background:
            return queued + 1  # computed when the queue is found empty
        if self._pending is None:
            return queued - lead
        return queued + n_act - lead  # after the pending chunk refills the queue

    def _encode_ahead(self, frame: _Frame) -> None:
        with torch.inference_mode():
            self._encode([frame])

    # -- inference -------------------------------------------------------------------------------
    def reset_seed(self, seed: int) -> None:
        self._gen.manual_seed(int(seed))

    def _frame(self, obs: Observation) -> _Frame:
        """The step's proprioception now; its images only when a chunk will need them (``_read_images``)."""
        state = self.normalizer.normalize("state", obs.proprio(quat=self.cfg.quat)).astype(np.float32)
        for cam in self.cfg.cameras:
            if cam not in obs.images:
                raise KeyError(
                    f"PVE-DP policy needs camera {cam!r}; the observation has {sorted(obs.images)} "
                    f"(trained cameras: {list(self.cfg.cameras)})"
                )
        return _Frame(state, obs.images)

    def _read_images(self, frames: Iterable[_Frame]) -> None:
        """Crop and resize the cameras of the frames that lack them (on the control thread, while
        their observations are current: a lazily rendering simulator renders them now)."""
        from skills.data import prepare_frame

        cfg = self.cfg
        for f in frames:
            if f.images is None:
                assert f.source is not None
                src = f.source
                f.images = np.stack(
                    [
                        prepare_frame(np.asarray(src[cam], dtype=np.uint8), cfg.image_size, cfg.crops.get(cam))
                        for cam in cfg.cameras
                    ]
                )
                f.source = None

    def _encode(self, frames: list[_Frame]) -> None:
        """Encode frames whose images were read (``_read_images``) on the control thread."""
        imgs = torch.from_numpy(np.stack([f.images for f in frames])).to(self.device)  # type: ignore[misc]
        feats = self.engine.encode(imgs.movedim(-1, -3).float())
        for f, x in zip(frames, feats):
            f.features = x

    @torch.inference_mode()
    def _features(self, frames: list[_Frame]) -> torch.Tensor:
        """(1, n_obs, n_cams * F): encodes, in one batch, only the frames not encoded before (or
        being encoded ahead: those it waits for)."""
        t0 = time.perf_counter()
        for f in frames:
            if f.encoding is not None:
                f.encoding.result()
                f.encoding = None
        unencoded = [f for f in dict.fromkeys(frames) if f.features is None]
        if unencoded:
            self._encode(unencoded)
        self.encode_ms.append((time.perf_counter() - t0) * 1e3)
        return torch.stack([f.features for f in frames if f.features is not None]).unsqueeze(0)

    @torch.inference_mode()
    def predict_chunk(self, frames: list[_Frame]) -> NDArray[np.float64]:
        """The whole un-normalised chunk (horizon, action_dim) for a history of frames."""
        self._read_images(frames)  # already read on the control thread when scheduled by ``act``
        with self._lock:
            t0 = time.perf_counter()
            state = torch.from_numpy(np.stack([f.state for f in frames])).unsqueeze(0).to(self.device)
            cond = self.model.global_cond(state, self._features(frames))
            shape = (1, self.cfg.horizon, self.cfg.action_dim)
            noise = torch.randn(shape, generator=self._gen, device=self.device) * self.noise_scale
            chunk = self.engine.sample(noise, cond)
            out = self.normalizer.unnormalize("action", chunk[0].cpu().numpy().astype(np.float64))
            self.chunk_ms.append((time.perf_counter() - t0) * 1e3)
            return out

    def _compute(self, frames: list[_Frame], offset: int) -> NDArray[np.float64]:
        chunk = self.predict_chunk(frames)
        start = self.cfg.n_obs_steps - 1 + offset
        return chunk[start : start + self.cfg.n_action_steps]

    def _drop_pending(self) -> None:
        if self._pending is not None:
            try:
                self._pending.result()
            except Exception:  # a failed prefetch of an abandoned episode must not stop a reset
                log.exception("the abandoned prefetched chunk failed")
            self._pending = None
