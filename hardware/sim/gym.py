"""A gymnasium ``Env`` per task, registered as ``RoboMatch/<CamelName>-v0`` (``RoboMatch/CleanTrash-v0``).

Observation: a ``Dict`` of ``qpos`` (14), ``qvel`` (14), ``ee_quat`` (2 x 4), ``base_pose`` (3) and,
when cameras are asked for, ``images`` (one ``uint8`` H x W x 3 box per camera). Action: a 16-vector
``Box``, the 14 joint targets (grippers normalised 0..1) then base (v, omega), bounded by the
robot's spec (physical units, as ``hardware.interface.Action``; wrap the env in
``gymnasium.wrappers.RescaleAction(env, -1.0, 1.0)`` for a normalised space). Reward: the number of
the task's stages reached so far in the episode (0..n, never decreasing), so the return tracks
progress the way ALOHA's stage rewards do. ``terminated`` when the task's final success holds,
``truncated`` after ``max_steps`` control steps.

Observation bounds. ``ee_quat`` lies in [-1, 1] and the base heading in [-pi, pi). Joint positions
and velocities and the base position have no physical bound in the simulator (joint limits are
soft, the base is unlimited), so their bounds are the largest magnitude ``SimRobot`` ever returns:
MuJoCo's divergence threshold ``mjMAXVAL`` (1e10 m, rad, m/s or rad/s; for the grippers the
normalised value that finger position or speed maps to), beyond which ``SimRobot.act`` raises
``SimulationDiverged`` instead of returning a state.

Info (plain data only: dicts, lists, tuples, numbers, strings and fresh numpy arrays, so that
``gymnasium.utils.env_checker.check_env`` can compare and copy it): ``stages`` (stage/subtask name
-> flag now), ``reached`` (sorted stage names reached this episode), ``step`` (control steps since
reset), ``object_poses`` (free object -> (7,) position then w-first quaternion), ``contacts``
(sorted list of touching body-name pairs) and ``extras`` (the task's privileged values, e.g.
``bin_pos``). Changed: the info used to carry the ``SimState`` object itself as ``info["sim"]``,
which cannot be compared (``check_env`` failed on every task), so it is gone: read the keys above,
rebuild the ``SimState`` with :func:`sim_state_from_info` (``task.success(sim_state_from_info(info))``),
or take the live one from ``env.unwrapped.sim_state``. ``check_env`` passes on every task's env,
wrapped or not; it still warns that the action space is not normalised (physical units, on
purpose) and, given a ``gym.make`` env, that the env is wrapped.

Registration reads only the registry's names, so tasks not written yet do not break it: making
such an env raises the registry's ``TaskUnavailableError``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hardware.interface import Action, Observation, SimState
from hardware.sim.tasks import task_names

if TYPE_CHECKING:
    from hardware.sim.render import CameraRenderer

ENV_PREFIX = "RoboMatch"

MAX_VALUE = 1e10
"""MuJoCo's ``mjMAXVAL``: ``SimRobot`` raises ``SimulationDiverged`` rather than return a larger qpos/qvel."""


def env_id(task: str) -> str:
    """``clean_trash`` -> ``RoboMatch/CleanTrash-v0``."""
    return f"{ENV_PREFIX}/{''.join(part.capitalize() for part in task.split('_'))}-v0"


def plain(value: Any) -> Any:
    """A deep copy of ``value`` made of plain data: fresh arrays, dicts, lists, tuples, Python scalars.

    Sets become sorted lists and numpy scalars Python numbers, so two infos of the same state
    compare equal and no two infos share a mutable object.
    """
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return tuple(plain(v) for v in value)
    if isinstance(value, list):
        return [plain(v) for v in value]
    if isinstance(value, (set, frozenset)):
        return [plain(v) for v in sorted(value)]
    return value


def sim_info(state: SimState) -> dict[str, Any]:
    """The plain-data form of a ``SimState`` that the env puts into its info (see the module docstring)."""
    return {
        "stages": dict(state.stages),
        "object_poses": {name: np.array(pose, dtype=np.float64) for name, pose in state.object_poses.items()},
        "contacts": sorted(state.contacts),
        "extras": plain(state.extras),
    }


def sim_state_from_info(info: Mapping[str, Any]) -> SimState:
    """Rebuild the ``SimState`` an info describes, e.g. to evaluate a task's predicates on it."""
    return SimState(
        object_poses={name: np.array(pose, dtype=np.float64) for name, pose in info["object_poses"].items()},
        contacts={(str(a), str(b)) for a, b in info["contacts"]},
        stages=dict(info["stages"]),
        extras=plain(info["extras"]),
    )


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
        from hardware.sim import model as rm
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
        n = spec.n_joints
        grip = np.zeros(n, dtype=bool)
        grip[list(spec.gripper_indices)] = True
        q_hi = np.where(grip, float(rm.finger_to_gripper(MAX_VALUE)), MAX_VALUE)
        q_lo = np.where(grip, float(rm.finger_to_gripper(-MAX_VALUE)), -MAX_VALUE)
        v_hi = np.where(grip, float(rm.finger_speed_to_gripper(MAX_VALUE)), MAX_VALUE)
        obs_spaces: dict[str, spaces.Space[Any]] = {
            "qpos": spaces.Box(q_lo, q_hi, (n,), np.float64),
            "qvel": spaces.Box(-v_hi, v_hi, (n,), np.float64),
            "ee_quat": spaces.Box(-1.0, 1.0, (spec.n_arms, 4), np.float64),
            "base_pose": spaces.Box(
                np.array([-MAX_VALUE, -MAX_VALUE, -np.pi]), np.array([MAX_VALUE, MAX_VALUE, np.pi]), (3,), np.float64
            ),
        }
        if self.cameras:
            obs_spaces["images"] = spaces.Dict({c: spaces.Box(0, 255, (h, w, 3), np.uint8) for c in self.cameras})
        self.observation_space = spaces.Dict(obs_spaces)
        low = np.concatenate([spec.lower(), -spec.base_limits()])
        high = np.concatenate([spec.upper(), spec.base_limits()])
        self.action_space = spaces.Box(low, high, (spec.action_dim,), np.float64)
        self._reached: set[str] = set()
        self._last: Observation | None = None

    @property
    def sim_state(self) -> SimState:
        """The privileged ``SimState`` of the latest observation (after ``reset`` or ``step``)."""
        if self._last is None or self._last.sim is None:
            raise RuntimeError("no observation yet: call reset() first")
        return self._last.sim

    def _convert(self, obs: Observation) -> dict[str, Any]:
        out: dict[str, Any] = {
            "qpos": obs.qpos.copy(),
            "qvel": obs.qvel.copy(),
            "ee_quat": obs.ee_quat.copy(),
            "base_pose": obs.base_pose.copy(),
        }
        if self.cameras:
            out["images"] = {c: obs.images[c].copy() for c in self.cameras}
        return out

    def _info(self, obs: Observation) -> dict[str, Any]:
        assert obs.sim is not None
        return {"reached": sorted(self._reached), "step": int(self.robot.step_count), **sim_info(obs.sim)}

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
        self.robot.act(Action.from_vector(action, self.robot.spec))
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
        """``cam_high`` of the current state (rgb_array, a fresh array), or None without a render mode."""
        if self.render_mode != "rgb_array":
            return None
        if self._last is not None and "cam_high" in self._last.images:
            return self._last.images["cam_high"].copy()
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
