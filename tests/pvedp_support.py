"""Synthetic demonstrations written with the real episode writer, for the PVE-DP tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hardware.episodes import EpisodeWriter
from hardware.interface import Action, Observation, SimState

SUBTASKS = ("reach", "lift")


def _quat(angle: float) -> np.ndarray:
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def frame(progress: float, done: bool, size: tuple[int, int] = (48, 64)) -> np.ndarray:
    """A dark frame with a bright square whose column follows ``progress`` and a green bar when ``done``."""
    h, w = size
    img = np.full((h, w, 3), 30, dtype=np.uint8)
    x = int(4 + progress * (w - 16))
    img[h // 3 : h // 3 + 10, x : x + 10] = 230
    if done:
        img[h - 8 :, :, 1] = 255
    return img


def write_demo(
    directory: Path,
    steps: int = 40,
    seed: int = 0,
    cameras: tuple[str, ...] = ("cam_high",),
    with_poses: bool = False,
) -> Path:
    """One episode: qpos follows a smooth seeded curve, the action is the next qpos, two subtasks.

    ``with_poses`` records a simulator state whose object ``square`` sits at x = the bright
    square's column progress (0..1), y = z = 0: what the frames show, as a privileged pose."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 1)
    w = EpisodeWriter(directory, task="synthetic", instruction="reach then lift", fps=50.0, durable=False)
    split = steps // 2
    for t in range(steps + 1):
        s = t / steps
        q = np.zeros(14)
        q[:6] = 0.5 * np.sin(2 * np.pi * (s + phase) + np.arange(6))
        q[6] = 1.0 - s
        q[7:13] = 0.3 * s
        q[13] = s
        if t == steps:
            break
        q_next = q.copy()
        s2 = (t + 1) / steps
        q_next[:6] = 0.5 * np.sin(2 * np.pi * (s2 + phase) + np.arange(6))
        q_next[6] = 1.0 - s2
        q_next[7:13] = 0.3 * s2
        q_next[13] = s2
        done = (t % split) >= split - 3
        obs = Observation(
            t=t * 0.02,
            qpos=q,
            qvel=np.zeros(14),
            effort=np.zeros(14),
            ee_quat=np.stack([_quat(s), _quat(-s)]),
            ee_gyro=np.zeros((2, 3)),
            base_vel=np.zeros(2),
            base_pose=np.zeros(3),
            images={cam: frame((t % split) / split, done) for cam in cameras},
            sim=SimState(object_poses={"square": np.array([(t % split) / split, 0, 0, 1, 0, 0, 0])})
            if with_poses
            else None,
        )
        w.add(obs, Action(qpos=q_next))
        if t == split - 1:
            w.mark_subtask_end(SUBTASKS[0])
        if t == steps - 1:
            w.mark_subtask_end(SUBTASKS[1])
    return w.close()


def observation_from(reader: object, i: int, cameras: tuple[str, ...] = ("cam_high",)) -> Observation:
    """Step ``i`` of an ``EpisodeReader`` as an ``Observation``."""
    r = reader
    return Observation(
        t=float(r.timestamps[i]),  # type: ignore[attr-defined]
        qpos=r.qpos[i],  # type: ignore[attr-defined]
        qvel=r.qvel[i],  # type: ignore[attr-defined]
        effort=r.effort[i],  # type: ignore[attr-defined]
        ee_quat=r.ee_quat[i],  # type: ignore[attr-defined]
        ee_gyro=r.ee_gyro[i],  # type: ignore[attr-defined]
        base_vel=r.base_vel[i],  # type: ignore[attr-defined]
        base_pose=r.base_pose[i],  # type: ignore[attr-defined]
        images={c: r.image(c, i) for c in cameras},  # type: ignore[attr-defined]
    )
