"""The robot interface every other layer talks to: spec, observation, action, robot.

Arrays are numpy, units SI, angles radians, quaternions w-first. Gripper entries of
``qpos`` are normalised (0 = closed, 1 = open, the ALOHA convention).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from hardware.kinematics import EEPose

FloatArray = NDArray[np.float64]

DT = 0.02
"""Control period in seconds (50 Hz)."""

ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
JOINT_NAMES: tuple[str, ...] = tuple(f"left_{j}" for j in ARM_JOINTS) + tuple(f"right_{j}" for j in ARM_JOINTS)
"""The RoboMatch robot's 14 arm joints in ALOHA order, left arm first."""

LEFT_GRIPPER = 6
RIGHT_GRIPPER = 13
GRIPPER_INDICES = (LEFT_GRIPPER, RIGHT_GRIPPER)

BASE_COMMAND = ("v", "omega")
"""The RoboMatch base command: linear (m/s) then angular (rad/s) velocity."""

CAMERA_NAMES = ("cam_high", "cam_left_wrist", "cam_right_wrist")

START_ARM_QPOS = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0, 1.0])
"""Start pose of one ViperX arm: six joints (rad) then the normalised gripper (1 = open)."""

QUAT_SIZE = 4
"""Entries of one end-effector quaternion (w, x, y, z)."""


class ActionError(ValueError):
    """An action that must not reach a robot (wrong shape, non-finite value)."""


@dataclass(frozen=True)
class ArmGroup:
    """One arm: the joints it owns (indices into ``RobotSpec.joint_names``) and which one is its gripper."""

    name: str
    joints: tuple[int, ...]
    gripper: int | None = None
    """Index (into ``joint_names``, one of ``joints``) of its normalised gripper; None: it has none."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "joints", tuple(int(j) for j in self.joints))  # JSON gives lists


ROBOMATCH_ARMS = (
    ArmGroup("left", tuple(range(0, LEFT_GRIPPER + 1)), LEFT_GRIPPER),
    ArmGroup("right", tuple(range(LEFT_GRIPPER + 1, RIGHT_GRIPPER + 1)), RIGHT_GRIPPER),
)
"""The RoboMatch arms: left joints 0-6, right 7-13, each six joints then its gripper."""


@dataclass(frozen=True)
class RobotDims:
    """The sizes of a robot's vectors (``RobotSpec.dims()``): what a learned policy's or checker's
    tensors are built for, small enough for their configs to carry; RoboMatch by default."""

    n_joints: int = len(JOINT_NAMES)
    n_arms: int = len(ROBOMATCH_ARMS)
    """Arms, each with one end-effector quaternion in ``Observation.ee_quat``."""
    base_dim: int = len(BASE_COMMAND)

    def __post_init__(self) -> None:
        if self.n_joints < 1 or self.n_arms < 0 or self.base_dim < 0:
            raise ValueError(f"a robot has at least one joint and no negative sizes, got {self}")

    def state_dim(self, quat: bool) -> int:
        """Length of ``Observation.proprio(quat)``: the joints, then each arm's quaternion."""
        return self.n_joints + (QUAT_SIZE * self.n_arms if quat else 0)

    @property
    def action_dim(self) -> int:
        """Length of ``Action.vector()``: joint targets, then the base command."""
        return self.n_joints + self.base_dim


@dataclass(frozen=True)
class RobotSpec:
    """What a robot is: its joints and their limits, its arms, its base, its cameras, its control period.

    Every layer above reads the robot's layout from here, never from constants. The defaults are
    the RoboMatch robot: 14 joints in ALOHA order (two arms of six joints and a gripper, left
    first) and a (v, omega) base.
    """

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
    arms: tuple[ArmGroup, ...] = ROBOMATCH_ARMS
    """The arm groups, in ``Observation.ee_quat`` order. Joints of no arm exist only for ``all`` skills."""
    base_command: tuple[str, ...] = BASE_COMMAND
    """Names of the base command's entries (``Action.base_vel``); empty: the robot has no base. The
    last entry is a turn rate (``max_base_angular``), any before it speeds (``max_base_linear``)."""

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        for name, bound in (("joint_lower", self.joint_lower), ("joint_upper", self.joint_upper)):
            if bound and len(bound) != n:
                raise ValueError(
                    f"RobotSpec.{name} has {len(bound)} entries for {n} joints: give one per joint or none"
                )
        names = [a.name for a in self.arms]
        if len(set(names)) != len(names):
            raise ValueError(f"RobotSpec.arms must have distinct names, got {names}")
        owner: dict[int, str] = {}
        for arm in self.arms:
            if not arm.joints:
                raise ValueError(f"arm {arm.name!r} owns no joints; give it the indices of its joints")
            for j in arm.joints:
                if not 0 <= j < n:
                    raise ValueError(f"arm {arm.name!r} names joint {j}; this robot's joints are 0..{n - 1}")
                if j in owner:
                    raise ValueError(
                        f"joint {j} ({self.joint_names[j]}) is in arms {owner[j]!r} and {arm.name!r}; "
                        "a joint belongs to one arm"
                    )
                owner[j] = arm.name
            if arm.gripper is not None and arm.gripper not in arm.joints:
                raise ValueError(f"arm {arm.name!r}: its gripper {arm.gripper} is not one of its joints {arm.joints}")

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_arms(self) -> int:
        return len(self.arms)

    @property
    def base_dim(self) -> int:
        """Entries of the base command (0: no base)."""
        return len(self.base_command)

    @property
    def has_base(self) -> bool:
        return bool(self.base_command)

    @property
    def action_dim(self) -> int:
        """Length of ``Action.vector()``: joint targets, then the base command."""
        return self.n_joints + self.base_dim

    @property
    def gripper_indices(self) -> tuple[int, ...]:
        """The grippers' joint indices, in arm order."""
        return tuple(a.gripper for a in self.arms if a.gripper is not None)

    def arm(self, name: str) -> ArmGroup:
        """The arm group ``name``; a ``KeyError`` naming the robot's arms when it has none of that name."""
        for a in self.arms:
            if a.name == name:
                return a
        raise KeyError(f"this robot has no arm {name!r}; its arms are {[a.name for a in self.arms]}")

    def gripper_of(self, arm: str) -> int:
        """The joint index of arm ``arm``'s gripper; a ``KeyError`` when there is no such arm or gripper."""
        gripper = self.arm(arm).gripper
        if gripper is None:
            raise KeyError(f"arm {arm!r} of this robot has no gripper")
        return gripper

    def dims(self) -> RobotDims:
        return RobotDims(n_joints=self.n_joints, n_arms=self.n_arms, base_dim=self.base_dim)

    def lower(self) -> FloatArray:
        return np.asarray(self.joint_lower, dtype=np.float64)

    def upper(self) -> FloatArray:
        return np.asarray(self.joint_upper, dtype=np.float64)

    def base_limits(self, linear: float | None = None, angular: float | None = None) -> FloatArray:
        """The largest magnitude of each base-command entry (see ``base_command``); ``linear`` and
        ``angular`` replace ``max_base_linear`` and ``max_base_angular``."""
        b = self.base_dim
        lim = np.full(b, float(self.max_base_linear if linear is None else linear))
        if b >= 2:
            lim[-1] = float(self.max_base_angular if angular is None else angular)
        return lim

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
            "lockstep": self.lockstep,
            "arms": [{"name": a.name, "joints": list(a.joints), "gripper": a.gripper} for a in self.arms],
            "base_command": list(self.base_command),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RobotSpec:
        """Rebuild a spec from ``to_dict()`` output; keys that older files lack take the RoboMatch defaults."""
        default = cls()
        arms = d.get("arms")
        return cls(
            joint_names=tuple(d["joint_names"]),
            joint_lower=tuple(float(x) for x in d["joint_lower"]),
            joint_upper=tuple(float(x) for x in d["joint_upper"]),
            camera_names=tuple(d["camera_names"]),
            image_shape=(int(d["image_shape"][0]), int(d["image_shape"][1])),
            dt=float(d["dt"]),
            max_base_linear=float(d["max_base_linear"]),
            max_base_angular=float(d["max_base_angular"]),
            lockstep=bool(d.get("lockstep", default.lockstep)),
            arms=default.arms
            if arms is None
            else tuple(ArmGroup(str(a["name"]), tuple(a["joints"]), a.get("gripper")) for a in arms),
            base_command=tuple(str(c) for c in d.get("base_command", default.base_command)),
        )


ROBOMATCH = RobotSpec()
"""The RoboMatch robot's layout (without joint limits): what every layer assumes when given no spec."""

Layout = RobotSpec | RobotDims
"""What an ``Action`` is checked against: a robot's spec, or just its sizes (a policy's config)."""


def _vector(name: str, value: Any, shape: tuple[int, ...]) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ActionError(f"Action.{name} must be numeric with shape {shape}: {exc}") from exc
    if arr.shape != shape:
        raise ActionError(f"Action.{name} must have shape {shape}, got {arr.shape}")
    # the method form: np.all(np.isfinite(a)) costs twice as much on a few numbers, and this runs
    # for every command of every tick
    if not np.isfinite(arr).all():
        bad = [int(i) for i in np.flatnonzero(~np.isfinite(arr.ravel()))]
        raise ActionError(f"Action.{name} has non-finite values at indices {bad}")
    return arr


@dataclass(frozen=True, init=False)
class Action:
    """One control command: joint targets (``RobotSpec.joint_names`` order, grippers normalised) and
    the base command (``RobotSpec.base_command``: (v, omega) on RoboMatch, empty without a base).

    Construction validates against ``spec`` (default ``ROBOMATCH``): a wrong shape or a NaN/inf is
    refused with an ``ActionError`` naming the field, so a bad action can never reach a robot.
    ``base_vel`` None is a stopped base of the spec's size.
    """

    qpos: FloatArray
    base_vel: FloatArray

    def __init__(self, qpos: Any, base_vel: Any = None, spec: Layout | None = None) -> None:
        layout = ROBOMATCH if spec is None else spec
        b = layout.base_dim
        object.__setattr__(self, "qpos", _vector("qpos", qpos, (layout.n_joints,)))
        object.__setattr__(self, "base_vel", _vector("base_vel", np.zeros(b) if base_vel is None else base_vel, (b,)))

    def vector(self) -> FloatArray:
        """The action as one vector: qpos then base_vel (the dataset layout)."""
        return np.concatenate([self.qpos, self.base_vel])

    @classmethod
    def from_vector(cls, vec: Any, spec: Layout | None = None) -> Action:
        """Split a ``vector()`` of ``spec``'s layout (default ``ROBOMATCH``) back into an action."""
        layout = ROBOMATCH if spec is None else spec
        arr = np.asarray(vec, dtype=np.float64)
        if arr.shape != (layout.action_dim,):
            raise ActionError(f"an action vector must have shape ({layout.action_dim},), got {arr.shape}")
        n = layout.n_joints
        return cls(arr[:n], arr[n:], layout)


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
    """Everything the robot reports at one timestamp (shapes from its ``RobotSpec``)."""

    t: float
    qpos: FloatArray
    """(n_joints,) measured joints, grippers normalised."""
    qvel: FloatArray
    effort: FloatArray
    ee_quat: FloatArray
    """(n_arms, 4) each arm's end-effector IMU orientation, in ``RobotSpec.arms`` order (RoboMatch:
    left then right), w-first, unit, w >= 0."""
    ee_gyro: FloatArray
    """(n_arms, 3)."""
    base_vel: FloatArray
    """(base_dim,) the measured base command, (v, omega) on RoboMatch."""
    base_pose: FloatArray
    """(3,) odometry x (m), y (m), theta (rad); zeros for a robot without a base."""
    images: Mapping[str, NDArray[np.uint8]] = field(default_factory=dict)
    """Camera name -> H x W x 3 uint8 frame (a ``LazyFrames`` mapping from a lazily rendering simulator)."""
    sim: SimState | None = None

    @classmethod
    def at_rest(
        cls,
        qpos: ArrayLike,
        spec: RobotSpec | None = None,
        t: float = 0.0,
        images: Mapping[str, NDArray[np.uint8]] | None = None,
        sim: SimState | None = None,
    ) -> Observation:
        """A robot of ``spec`` (default RoboMatch) standing still at joints ``qpos``: zero
        velocities, efforts, gyros and base motion, identity wrist orientations, the base at the
        origin. For tests, benchmarks and synthetic data that need a well-formed observation."""
        spec = spec if spec is not None else ROBOMATCH
        n, arms = spec.n_joints, len(spec.arms)
        q = np.array(qpos, dtype=np.float64)
        if q.shape != (n,):
            raise ValueError(f"qpos has shape {q.shape}; this robot has {n} joints")
        return cls(
            t=float(t),
            qpos=q,
            qvel=np.zeros(n),
            effort=np.zeros(n),
            ee_quat=np.tile([1.0, 0.0, 0.0, 0.0], (arms, 1)),
            ee_gyro=np.zeros((arms, 3)),
            base_vel=np.zeros(spec.base_dim),
            base_pose=np.zeros(3),
            images=dict(images or {}),
            sim=sim,
        )

    @cached_property
    def ee_pose(self) -> dict[str, EEPose]:
        """RoboMatch only: ``"left"`` / ``"right"`` -> the gripper's grip point and orientation in the base frame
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
