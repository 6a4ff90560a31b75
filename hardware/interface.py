"""The robot interface every other layer talks to: spec, observation, action, robot.

Arrays are numpy, units SI, angles radians, quaternions w-first. Gripper entries of
``qpos`` are normalised (0 = closed, 1 = open, the ALOHA convention).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from hardware.kinematics import EEPose

FloatArray = NDArray[np.float64]

DT = 0.02
"""Control period in seconds (50 Hz)."""

ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
JOINT_NAMES: tuple[str, ...] = tuple(f"left_{j}" for j in ARM_JOINTS) + tuple(f"right_{j}" for j in ARM_JOINTS)
"""The 14 arm joints in ALOHA order, left arm first."""

LEFT_GRIPPER = 6
RIGHT_GRIPPER = 13
GRIPPER_INDICES = (LEFT_GRIPPER, RIGHT_GRIPPER)

CAMERA_NAMES = ("cam_high", "cam_left_wrist", "cam_right_wrist")

START_ARM_QPOS = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 1.0])
"""Start pose of one arm: six joints (rad) then the normalised gripper (1 = open)."""


class ActionError(ValueError):
    """An action that must not reach a robot (wrong shape, non-finite value)."""


@dataclass(frozen=True)
class RobotSpec:
    """What a robot is: its joints and their limits, its cameras, its control period."""

    joint_names: tuple[str, ...] = JOINT_NAMES
    joint_lower: tuple[float, ...] = ()
    joint_upper: tuple[float, ...] = ()
    camera_names: tuple[str, ...] = CAMERA_NAMES
    image_shape: tuple[int, int] = (240, 320)
    dt: float = DT
    max_base_linear: float = 0.5
    max_base_angular: float = 1.0
    lockstep: bool = False
    """True for a robot whose time advances only when it is commanded (a simulator: one ``act`` is
    one ``dt``). An executive runs such a robot in lockstep, and any other at wall-clock rate."""

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def lower(self) -> FloatArray:
        return np.asarray(self.joint_lower, dtype=np.float64)

    def upper(self) -> FloatArray:
        return np.asarray(self.joint_upper, dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        return {
            "joint_names": list(self.joint_names),
            "joint_lower": list(self.joint_lower),
            "joint_upper": list(self.joint_upper),
            "camera_names": list(self.camera_names),
            "image_shape": list(self.image_shape),
            "dt": self.dt,
            "max_base_linear": self.max_base_linear,
            "max_base_angular": self.max_base_angular,
        }


def _vector(name: str, value: Any, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ActionError(f"Action.{name} must be numeric with shape {shape}: {exc}") from exc
    if arr.shape != shape:
        raise ActionError(f"Action.{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(arr.ravel()))]
        raise ActionError(f"Action.{name} has non-finite values at indices {bad}")
    return arr


@dataclass(frozen=True)
class Action:
    """One control command: 14 joint targets (gripper normalised) and base velocity (v, omega).

    Construction validates: a wrong shape or a NaN/inf is refused with an ``ActionError``
    naming the field, so a bad action can never reach a robot.
    """

    qpos: FloatArray
    base_vel: FloatArray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self) -> None:
        object.__setattr__(self, "qpos", _vector("qpos", self.qpos, (14,)))
        object.__setattr__(self, "base_vel", _vector("base_vel", self.base_vel, (2,)))

    def vector(self) -> FloatArray:
        """The action as one 16-vector: qpos then base_vel (the dataset layout)."""
        return np.concatenate([self.qpos, self.base_vel])

    @classmethod
    def from_vector(cls, vec: Any) -> Action:
        arr = np.asarray(vec, dtype=np.float64)
        if arr.shape != (16,):
            raise ActionError(f"an action vector must have shape (16,), got {arr.shape}")
        return cls(qpos=arr[:14], base_vel=arr[14:])


@dataclass
class SimState:
    """Privileged simulator state: object poses, contacts, per-stage flags (simulation only)."""

    object_poses: dict[str, FloatArray] = field(default_factory=dict)
    """name -> (7,) position (m) then quaternion (w-first)."""
    contacts: set[tuple[str, str]] = field(default_factory=set)
    """Pairs of touching bodies/geoms (sorted names)."""
    stages: dict[str, bool] = field(default_factory=dict)
    """subtask name -> predicate value now."""
    extras: dict[str, Any] = field(default_factory=dict)

    def touching(self, a: str, b: str) -> bool:
        return (a, b) in self.contacts or (b, a) in self.contacts


@dataclass
class Observation:
    """Everything the robot reports at one timestamp."""

    t: float
    qpos: FloatArray
    qvel: FloatArray
    effort: FloatArray
    ee_quat: FloatArray
    """(2, 4) left then right end-effector IMU orientation, w-first, unit, w >= 0."""
    ee_gyro: FloatArray
    base_vel: FloatArray
    base_pose: FloatArray
    """(3,) odometry x (m), y (m), theta (rad)."""
    images: dict[str, NDArray[np.uint8]] = field(default_factory=dict)
    sim: SimState | None = None

    @cached_property
    def ee_pose(self) -> dict[str, EEPose]:
        """``"left"`` / ``"right"`` -> the gripper's grip point and orientation in the base frame
        (``EEPose``: pos (3,) m, quat (4,) w-first), by forward kinematics of the measured joints
        (``hardware.kinematics``): the same computation on the simulated and the real robot."""
        from hardware.kinematics import ee_poses

        return ee_poses(self.qpos)

    def proprio(self, quat: bool = True) -> FloatArray:
        """Proprioception vector P = concat(qpos, ee_quat) (PVE-DP's rich proprioception)."""
        if quat:
            return np.concatenate([self.qpos, self.ee_quat.reshape(-1)])
        return self.qpos.copy()


@runtime_checkable
class Robot(Protocol):
    """A robot, real or simulated: connect, observe, act, stop, disconnect.

    ``stop()`` holds the arms where they are and zeroes the base; it is idempotent and
    never raises, so it is safe on every exit path.
    """

    @property
    def spec(self) -> RobotSpec: ...

    def connect(self) -> None: ...

    def observe(self) -> Observation: ...

    def act(self, action: Action) -> None: ...

    def stop(self) -> None: ...

    def disconnect(self) -> None: ...

    def __enter__(self) -> Robot: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class RobotBase:
    """Context-manager plumbing shared by robots: ``with robot:`` connects, then stops and disconnects."""

    def __enter__(self) -> Self:
        self.connect()  # type: ignore[attr-defined]
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            self.stop()  # type: ignore[attr-defined]
        finally:
            self.disconnect()  # type: ignore[attr-defined]


class RobotWrapper(RobotBase):
    """A Robot decorator: delegates everything to ``robot``; subclasses override what they add.

    Used for things that watch or shape a run from outside the control loop (recording to
    Rerun, a film strip, rendering on demand) without the robot or the executive knowing.
    Unknown attributes (``step_count``, ``model``, ``task``, ...) fall through to the robot.
    """

    def __init__(self, robot: Robot) -> None:
        self.robot = robot

    def __getattr__(self, name: str) -> Any:
        if name == "robot":  # not yet set (during unpickling or a failed __init__)
            raise AttributeError(name)
        return getattr(self.robot, name)

    @property
    def spec(self) -> RobotSpec:
        return self.robot.spec

    def connect(self) -> None:
        self.robot.connect()

    def observe(self) -> Observation:
        return self.robot.observe()

    def act(self, action: Action) -> None:
        self.robot.act(action)

    def stop(self) -> None:
        self.robot.stop()

    def disconnect(self) -> None:
        self.robot.disconnect()
