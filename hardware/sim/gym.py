"""A gymnasium ``Env`` per task, registered as ``RoboMatch/<CamelName>-v0`` (``RoboMatch/CleanTrash-v0``).

Observation: a ``Dict`` of ``qpos`` (14), ``qvel`` (14), ``ee_quat`` (2 x 4), ``base_pose`` (3) and,
when cameras are asked for, ``images`` (one ``uint8`` H x W x 3 box per camera). Action: a 16-vector
``Box``, the 14 joint targets (grippers normalised 0..1) then base (v, omega), bounded by the
robot's spec. Reward: the number of the task's stages reached so far in the episode (0..n, never
decreasing), so the return tracks progress the way ALOHA's stage rewards do. ``terminated``
when the task's final success holds, ``truncated`` after ``max_steps`` control steps.

Registration reads only the registry's names, so tasks not written yet do not break it: making
such an env raises the registry's ``TaskUnavailableError``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hardware.interface import Action, Observation
from hardware.sim.tasks import task_names

if TYPE_CHECKING:
    from hardware.sim.render import CameraRenderer

ENV_PREFIX = "RoboMatch"


def env_id(task: str) -> str:
    """``clean_trash`` -> ``RoboMatch/CleanTrash-v0``."""
    return f"{ENV_PREFIX}/{''.join(part.capitalize() for part in task.split('_'))}-v0"


class RoboMatchEnv(gym.Env[dict[str, Any], np.ndarray]):
    """One task of the simulated RoboMatch as a gymnasium environment."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task: str,
        cameras: Sequence[str] = ("cam_high",),
        image_size: tuple[int, int] = (240, 320),
        max_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        from hardware.sim.robot import SimRobot

        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.cameras = tuple(cameras)
        self.robot = SimRobot(task, seed=0, cameras=self.cameras, image_size=image_size, render=bool(self.cameras))
        self._render_cam: CameraRenderer | None = None
        self.max_steps = int(max_steps) if max_steps is not None else self.robot.task.max_steps
        spec = self.robot.spec
        h, w = spec.image_shape
        obs_spaces: dict[str, spaces.Space[Any]] = {
            "qpos": spaces.Box(-np.inf, np.inf, (14,), np.float64),
            "qvel": spaces.Box(-np.inf, np.inf, (14,), np.float64),
            "ee_quat": spaces.Box(-1.0, 1.0, (2, 4), np.float64),
            "base_pose": spaces.Box(-np.inf, np.inf, (3,), np.float64),
        }
        if self.cameras:
            obs_spaces["images"] = spaces.Dict({c: spaces.Box(0, 255, (h, w, 3), np.uint8) for c in self.cameras})
        self.observation_space = spaces.Dict(obs_spaces)
        low = np.concatenate([spec.lower(), [-spec.max_base_linear, -spec.max_base_angular]])
        high = np.concatenate([spec.upper(), [spec.max_base_linear, spec.max_base_angular]])
        self.action_space = spaces.Box(low, high, (16,), np.float64)
        self._reached: set[str] = set()
        self._last: Observation | None = None

    def _convert(self, obs: Observation) -> dict[str, Any]:
        out: dict[str, Any] = {"qpos": obs.qpos, "qvel": obs.qvel, "ee_quat": obs.ee_quat, "base_pose": obs.base_pose}
        if self.cameras:
            out["images"] = {c: obs.images[c] for c in self.cameras}
        return out

    def _info(self, obs: Observation) -> dict[str, Any]:
        assert obs.sim is not None
        return {
            "stages": dict(obs.sim.stages),
            "reached": sorted(self._reached),
            "sim": obs.sim,
            "step": self.robot.step_count,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        obs = self.robot.reset(seed)
        self._reached = set()
        self._last = obs
        return self._convert(obs), self._info(obs)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        self.robot.act(Action.from_vector(action))
        obs = self.robot.observe()
        self._last = obs
        assert obs.sim is not None
        for stage in self.robot.task.stages():
            if obs.sim.stages.get(stage.name, False):
                self._reached.add(stage.name)
        reward = float(len(self._reached))
        terminated = bool(self.robot.task.success(obs.sim))
        truncated = not terminated and self.robot.step_count >= self.max_steps
        return self._convert(obs), reward, terminated, truncated, self._info(obs)

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """``cam_high`` of the current state (rgb_array), or None without a render mode."""
        if self.render_mode != "rgb_array":
            return None
        if self._last is not None and "cam_high" in self._last.images:
            return self._last.images["cam_high"]
        if self._render_cam is None:
            from hardware.sim.render import CameraRenderer

            self._render_cam = CameraRenderer(self.robot.model, *self.robot.image_size)
        return self._render_cam.render(self.robot.data, ["cam_high"])["cam_high"]

    def close(self) -> None:
        if self._render_cam is not None:
            self._render_cam.close()
            self._render_cam = None
        self.robot.disconnect()


def register_envs() -> list[str]:
    """Register ``RoboMatch/<CamelName>-v0`` for every registered task name; returns the ids."""
    ids = []
    for name in task_names():
        eid = env_id(name)
        if eid not in gym.registry:
            gym.register(id=eid, entry_point="hardware.sim.gym:RoboMatchEnv", kwargs={"task": name})
        ids.append(eid)
    return ids


register_envs()
