"""Synthetic observations and actions shared by the hardware tests (deterministic from a seed)."""

from __future__ import annotations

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
