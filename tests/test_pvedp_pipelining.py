"""PVE-DP encodes a chunk's older frames ahead, in its worker thread, and that changes no action."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest
import torch

from hardware.interface import Observation
from hardware.sim.frames import LazyFrames
from robomatch_bt.testing import random_observation
from skills.normalize import MinMaxNormalizer
from skills.pvedp.config import preset
from skills.pvedp.model import PVEDPModel
from skills.pvedp.policy import PVEDPPolicy


def _model() -> PVEDPModel:
    torch.manual_seed(0)
    return PVEDPModel(preset("tiny")).eval()  # n_obs_steps 2, horizon 8, 4 actions per chunk


def _normalizer(model: PVEDPModel) -> MinMaxNormalizer:
    cfg = model.cfg
    return MinMaxNormalizer(
        {
            "state": {"min": -np.ones(cfg.state_dim), "max": np.ones(cfg.state_dim)},
            "action": {"min": -np.ones(cfg.action_dim), "max": np.ones(cfg.action_dim)},
        }
    )


def _observations(cfg: object, n: int) -> list[Observation]:
    rng = np.random.default_rng(7)
    return [random_observation(rng, cfg.cameras, cfg.image_size, t=i * 0.02) for i in range(n)]  # type: ignore[attr-defined]


class _CountingEncoder:
    """Wraps an engine's ``encode``: which thread encoded how many frames."""

    def __init__(self, policy: PVEDPPolicy) -> None:
        self.calls: list[tuple[str, int]] = []
        inner = policy.engine.encode

        def encode(images: torch.Tensor) -> torch.Tensor:
            self.calls.append((threading.current_thread().name, int(images.shape[0])))
            return inner(images)

        policy.engine.encode = encode  # type: ignore[method-assign]


def _run(policy: PVEDPPolicy, observations: list[Observation]) -> np.ndarray:
    try:
        return np.stack([policy.act(o).vector() for o in observations])
    finally:
        policy.close()


@pytest.mark.parametrize("background", [False, True])
def test_a_chunk_encodes_only_its_newest_frame(background: bool) -> None:
    model = _model()
    policy = PVEDPPolicy(model, _normalizer(model), seed=1, background=background, prefetch_lead=1)
    counter = _CountingEncoder(policy)
    _run(policy, _observations(model.cfg, 25))
    chunks = len(policy.chunk_ms)
    assert chunks >= 6
    # one frame per encode call: the older observation step was encoded when it arrived, off the
    # control thread; the very first chunk's history is its one frame repeated
    assert all(n == 1 for _, n in counter.calls), counter.calls
    ahead = [name for name, _ in counter.calls if name.startswith("pvedp-prefetch")]
    assert len(ahead) >= chunks - 1, counter.calls
    assert len(counter.calls) <= 2 * chunks  # each chunk's two frames encoded once, none wasted


@pytest.mark.parametrize("background", [False, True])
def test_encoding_ahead_changes_no_action(background: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    model = _model()
    observations = _observations(model.cfg, 21)
    pipelined = _run(PVEDPPolicy(model, _normalizer(model), seed=1, background=background), observations)
    inline = PVEDPPolicy(model, _normalizer(model), seed=1, background=background)
    monkeypatch.setattr(inline, "_steps_to_next_chunk", lambda: 0)  # never ahead: all in the chunk
    counter = _CountingEncoder(inline)
    reference = _run(inline, observations)
    assert any(n == 2 for _, n in counter.calls)  # the reference really encoded both frames per chunk
    # equal up to float rounding (a batch of one frame vs two takes other kernels); a wrong or stale
    # frame would move actions by whole percent of their range
    np.testing.assert_allclose(pipelined, reference, atol=1e-4)


def test_never_wait_holds_until_the_first_chunk_and_skips_the_actions_it_missed() -> None:
    import time

    model = _model()
    cfg = model.cfg
    observations = _observations(cfg, 30)
    policy = PVEDPPolicy(model, _normalizer(model), seed=1, noise_scale=0.0, never_wait=True)
    slow = policy.engine.denoise

    def denoise(x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        time.sleep(0.004)  # ten DDIM steps: a chunk takes >= 40 ms, two control periods
        return slow(x, t, cond)

    policy.engine.denoise = denoise  # type: ignore[method-assign]
    got, act_s, held_after = [], [], []
    try:
        for obs in observations:
            t0 = time.perf_counter()
            got.append(policy.act(obs).vector())
            act_s.append(time.perf_counter() - t0)
            held_after.append(policy.held_steps)
            time.sleep(0.02)  # the robot's 50 Hz period
    finally:
        policy.close()
    held = next(k for k, h in enumerate(held_after) if h == k)  # the first step that was not a hold
    assert held >= 2  # the first chunk was not ready for at least two periods
    assert max(act_s) < 0.02  # and act never waited for it
    first = observations[0]
    for k in range(held):  # held: the arms where they were, the base stopped
        np.testing.assert_allclose(got[k][:14], first.qpos)
        np.testing.assert_array_equal(got[k][14:], 0.0)
    # the first chunk was planned from the first frame and started where the time had got to
    reference = PVEDPPolicy(model, _normalizer(model), seed=1, noise_scale=0.0)
    frame0 = reference._frame(first)
    chunk = reference.predict_chunk([frame0] * cfg.n_obs_steps)
    # (a chunk later than all its actions still gives its last)
    skipped = min(held, cfg.n_action_steps - 1)
    np.testing.assert_allclose(got[held], chunk[cfg.n_obs_steps - 1 + skipped], atol=1e-4)


def test_in_lockstep_a_policy_waits_so_a_seed_repeats_itself() -> None:
    model = _model()
    observations = _observations(model.cfg, 12)
    a = _run(PVEDPPolicy(model, _normalizer(model), seed=1, background=True), observations)
    b = _run(PVEDPPolicy(model, _normalizer(model), seed=1, background=True), observations)
    np.testing.assert_array_equal(a, b)


class _ExpiringImages:
    """Observations whose images, like a lazily rendering simulator's, can be read only until the
    next observation arrives; records which steps were read."""

    def __init__(self, observations: list[Observation]) -> None:
        self.observations = observations
        self.step = -1
        self.read: set[int] = set()

    def __iter__(self):  # type: ignore[no-untyped-def]
        for k, obs in enumerate(self.observations):
            self.step = k
            frames = dict(obs.images)

            def render(cam: str, k: int = k, frames: dict = frames) -> np.ndarray:  # type: ignore[type-arg]
                self.read.add(k)
                return frames[cam]

            yield dataclasses.replace(obs, images=LazyFrames(tuple(frames), render, lambda k=k: self.step == k))


@pytest.mark.parametrize("background", [False, True])
def test_only_the_steps_a_chunk_reads_have_their_images_read_and_no_action_changes(background: bool) -> None:
    model = _model()
    cfg = model.cfg
    observations = _observations(cfg, 26)
    reference = _run(PVEDPPolicy(model, _normalizer(model), seed=1, background=background), observations)
    expiring = _ExpiringImages(observations)
    policy = PVEDPPolicy(model, _normalizer(model), seed=1, background=background)
    got = _run_each(policy, expiring)  # a stale read would raise StaleFrameError
    np.testing.assert_array_equal(got, reference)
    chunks = len(policy.chunk_ms)
    assert len(expiring.read) <= chunks * cfg.n_obs_steps < len(observations)


def test_in_real_time_every_steps_images_are_read() -> None:
    model = _model()
    expiring = _ExpiringImages(_observations(model.cfg, 12))
    _run_each(PVEDPPolicy(model, _normalizer(model), seed=1, never_wait=True), expiring)
    assert expiring.read == set(range(12))  # a late chunk may need any of them


def _run_each(policy: PVEDPPolicy, observations: _ExpiringImages) -> np.ndarray:
    try:
        return np.stack([policy.act(o).vector() for o in observations])
    finally:
        policy.close()
