"""Shared by the hardware tests: synthetic observations and actions (deterministic from a seed), polling, a control loop."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import numpy as np

from hardware.interface import Action, Observation


def make_obs(
    i: int, rng: np.random.Generator, cams: tuple[str, ...] = (), shape: tuple[int, int] = (48, 64), dt: float = 0.02
) -> Observation:
    q = rng.normal(size=(2, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1])
    images = {}
    for k, cam in enumerate(cams):
        img = np.zeros((*shape, 3), dtype=np.uint8)
        img[..., 0] = (i * 7 + k * 50) % 256
        img[..., 1] = np.linspace(0, 255, shape[1], dtype=np.uint8)[None, :]
        img[..., 2] = 40 * k
        images[cam] = img
    return Observation(
        t=i * dt,
        qpos=rng.normal(size=14),
        qvel=rng.normal(size=14),
        effort=rng.normal(size=14),
        ee_quat=q,
        ee_gyro=rng.normal(size=(2, 3)),
        base_vel=rng.normal(size=2),
        base_pose=rng.normal(size=3),
        images=images,
    )


def make_action(rng: np.random.Generator) -> Action:
    return Action(qpos=rng.normal(size=14), base_vel=rng.normal(size=2))


def wait_for(cond: Callable[[], bool], timeout: float = 2.0, poll_s: float = 0.005) -> bool:
    """Poll ``cond`` until it holds or ``timeout`` passes (generous bounds for a loaded machine)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll_s)
    return cond()


class ControlLoop:
    """A control loop in a thread: calls ``step()`` every ``period_s`` (50 Hz) until ``silence()`` or an error."""

    def __init__(self, step: Callable[[], object], period_s: float = 0.02) -> None:
        self.step = step
        self.period_s = period_s
        self.calls = 0
        self.last_call_t = -math.inf
        """Monotonic time at which the last successful ``step()`` returned."""
        self.errors: list[BaseException] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test control loop", daemon=True)

    def start(self) -> ControlLoop:
        self._thread.start()
        return self

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.step()
            except Exception as exc:
                self.errors.append(exc)
                return
            self.calls += 1
            self.last_call_t = time.monotonic()
            next_t += self.period_s
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    def silence(self) -> float:
        """Stop calling (the loop goes silent, as a hung or crashed executive would); returns ``last_call_t``."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        return self.last_call_t

    @property
    def running(self) -> bool:
        return self._thread.is_alive()
