"""The RoboMatch MJCF, built from primitive geometry: two ViperX-300 arms on a Tracer base.

Frames. The world is z-up. The robot's base frame has x forward, y to the left, z up, its origin
on the floor under the centre of the Tracer. The base moves in the plane through three joints
(``base_x``, ``base_y`` slides and the ``base_yaw`` hinge) that ``SimRobot`` drives kinematically
so that x' = v cos(theta), y' = v sin(theta), theta' = omega hold exactly (no slip, deterministic).
The arms stand on a frame at the front of the base, facing forward, ``ARM_SPACING`` apart, their
mounts at ``TABLE_HEIGHT`` above the floor; a mast at the back carries ``cam_high``, looking down
at the workspace in front of the arms.

The static ALOHA layout on this mobile robot. ALOHA puts both arm bases on the table surface
(z = 0), the left at x = -0.469, the right at x = +0.469 facing it, both at y = 0.5, and spawns
objects near y = 0.5 between them. Here the robot is parked in front of a table whose surface is
at the arms' mount height (so ALOHA's z = 0 is ``TABLE_HEIGHT``), and a point (x, y) of the
ALOHA table maps into the robot's base frame by :func:`aloha_to_base`:

    base_x = ARM_MOUNT_X + ALOHA_REACH + (y - 0.5)      (ALOHA's depth -> forward)
    base_y = -x                                          (ALOHA's left->right axis -> rightward)

Lateral offsets keep their metres and sign convention (positive ALOHA x is the right arm's side),
and ALOHA's depth band y in [0.4, 0.6] becomes a band centred ``ALOHA_REACH`` ahead of the arm
mounts, where both arms reach the table comfortably. So "cube x in [0, 0.2], y in [0.4, 0.6]"
keeps its meaning: on the right arm's side of the centre line, within 0.1 m of the reach line.

Collision groups (contype / conaffinity bits): 1 static scenery (floor, tables, bins), 2 loose
objects, 4 arm links, 8 finger pads. Links and pads touch scenery and objects, never each other;
the base geometry is visual only (the base is kinematic). Tasks add scenery with ``STATIC`` and
objects with ``OBJECT`` (see :class:`Scene`).

Numerical stability. The gains are the ALOHA simulation's stiff, undamped position servos
(FACTS.md), and the distal links are light (about 4e-4 kg m^2 about wrist_rotate, 1e-3 about
forearm_roll). Without rotor inertia a full-range target step accelerated them at ~1e5 rad/s^2 to
hundreds of rad/s within a few 2 ms steps (wrist_rotate: 176 rad/s after the first step); the joint
limits were then overrun by radians and the velocity-dependent forces grew until MuJoCo reported
NaN/huge qacc: 8-13 % of random actions diverged. Every arm joint therefore carries
``JOINT_ARMATURE``, the reflected inertia of its geared servo's rotor, which bounds those
accelerations; with it the arms never diverge in 10,000 random steps per task
(``benchmarks/random_actions.py``) and the scripted experts' episodes are unchanged. It is set in
:func:`build_model` after compilation (see there why not in the MJCF).

Thin free bodies: MuJoCo's semi-implicit Euler integrator adds energy to a thin free body tumbling
without contact. Insertion's peg and socket, when random actions knock them off the table at a
few hundred rad/s, spun up (about 2x per 5 control steps) until the step diverged: 9 of 50,000
random steps on insertion. ``implicitfast`` or rotational damping on free bodies remove it, but
both change how held objects sit in the fingers (the deliver_tool expert then drops the screw
while driving, 23 of 50; damping strong enough on the peg alone drops the insertion expert to
9 of 50); so the model keeps Euler and ``SimRobot`` limits free objects' spin to
``hardware.sim.robot.MAX_SPIN`` between control steps, a speed no handled object comes near.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    import mujoco

Vec: TypeAlias = Sequence[float] | NDArray[Any]
"""A small vector given as a sequence or a numpy array."""

SIDES = ("left", "right")

TIMESTEP = 0.002
"""Physics timestep (s); ten steps make one 50 Hz control step."""
SUBSTEPS = 10

TABLE_HEIGHT = 0.75
"""Height of the arm mounts above the floor, and of every task table's surface (m)."""
ARM_MOUNT_X = 0.25
"""Arm mounts, forward of the base origin (m)."""
ARM_SPACING = 0.6
"""Distance between the two arm mounts (m)."""
ALOHA_REACH = 0.35
"""How far ahead of the arm mounts ALOHA's reach line (its y = 0.5) lies (m)."""
TABLE_EDGE_X = 0.40
"""Where a task table's near edge goes in the parked robot's frame (m); the base front is at 0.35."""

BASE_HALF = (0.35, 0.285)
"""Half footprint of the Tracer chassis (m): 0.70 x 0.57."""
WHEEL_TRACK = 0.50
WHEEL_RADIUS = 0.08
MAX_BASE_LINEAR = 0.5
MAX_BASE_ANGULAR = 1.0

JOINT_ARMATURE = 0.05
"""Reflected rotor inertia of each arm joint's servo (kg m^2), N^2 J_rotor: chosen, not measured (with
the XM540-W270's 272.5:1 gear it implies J_rotor ~ 7e-7 kg m^2), and of the order MuJoCo Menagerie's
system-identified ViperX (ALOHA 2) model uses (0.008 to 0.4). Chosen by measurement: of 2,000 random
steps on transfer_cube, 219 diverged with none, 23 with 0.001, none with 0.01 or 0.05; 0.05 for
margin (the fastest arm joint under random actions: ~330 rad/s with 0.01, ~165 with 0.05), and
the experts' episodes are unchanged with it."""

FINGER_CLOSED = 0.021
FINGER_OPEN = 0.057
"""Finger slide range (m); the left finger moves on +y, the right on -y of gripper_link."""

# Collision bits.
STATIC = 1
OBJECT = 2
LINK = 4
PAD = 8


@dataclass(frozen=True)
class LinkSpec:
    """One body of the ViperX-300 chain: its offset in the parent, joint, axis, range, mass."""

    body: str
    pos: tuple[float, float, float]
    joint: str
    axis: tuple[float, float, float]
    range: tuple[float, float]
    mass: float
    frictionloss: float
    kp: float
    forcerange: float | None


PI = 3.14158
ARM_CHAIN: tuple[LinkSpec, ...] = (
    LinkSpec("shoulder_link", (0, 0, 0.079), "waist", (0, 0, 1), (-PI, PI), 0.7986, 50, 800, 150),
    LinkSpec("upper_arm_link", (0, 0, 0.04805), "shoulder", (0, 1, 0), (-1.85005, 1.25664), 0.7926, 60, 1600, 300),
    LinkSpec("upper_forearm_link", (0.05955, 0, 0.3), "elbow", (0, 1, 0), (-1.76278, 1.6057), 0.3222, 60, 800, 100),
    LinkSpec("lower_forearm_link", (0.2, 0, 0), "forearm_roll", (1, 0, 0), (-PI, PI), 0.4148, 30, 10, 100),
    LinkSpec("wrist_link", (0.1, 0, 0), "wrist_angle", (0, 1, 0), (-1.8675, 2.23402), 0.1154, 30, 50, None),
    LinkSpec("gripper_link", (0.069744, 0, 0), "wrist_rotate", (1, 0, 0), (-PI, PI), 0.2517, 30, 20, None),
)
"""The six revolute links of one arm, in chain order (FACTS.md)."""

FINGERS: tuple[LinkSpec, ...] = (
    LinkSpec(
        "left_finger_link",
        (0.0687, 0, 0),
        "left_finger",
        (0, 1, 0),
        (FINGER_CLOSED, FINGER_OPEN),
        0.0348,
        30,
        200,
        None,
    ),
    LinkSpec(
        "right_finger_link",
        (0.0687, 0, 0),
        "right_finger",
        (0, 1, 0),
        (-FINGER_OPEN, -FINGER_CLOSED),
        0.0348,
        30,
        200,
        None,
    ),
)

ARM_JOINT_NAMES = tuple(link.joint for link in ARM_CHAIN)
START_ARM_JOINTS = (0.0, -0.96, 1.16, 0.0, -0.3, 0.0)

PAD_HALF = (0.02, 0.005, 0.012)
"""Finger pad box half sizes (m): along the finger, across (thickness), vertical."""
PAD_X = 0.03
"""Pad centre ahead of the finger body origin (m)."""
PAD_INSET = 0.0155
"""Pad centre inward of the finger body origin (m): closed fingers leave a 1 mm gap."""
GRIP_SITE_X = FINGERS[0].pos[0] + PAD_X
"""The pinch point between the pads, ahead of gripper_link's origin (m)."""

WRIST_CAMERA_FOVY = 45.0
"""Wrist camera field of view (deg); ALOHA's sim uses 20, the real cameras are wider."""
CAM_HIGH_FOVY = 78.0


def gripper_to_finger(g: float | np.ndarray) -> np.ndarray:
    """Normalised gripper (0 closed, 1 open) -> left finger slide (m); the right finger is its negative."""
    return FINGER_CLOSED + np.clip(np.asarray(g, dtype=np.float64), 0.0, 1.0) * (FINGER_OPEN - FINGER_CLOSED)


def finger_to_gripper(q: float | np.ndarray) -> np.ndarray:
    """Left finger slide (m) -> normalised gripper (0 closed, 1 open); the inverse of gripper_to_finger."""
    return (np.asarray(q, dtype=np.float64) - FINGER_CLOSED) / (FINGER_OPEN - FINGER_CLOSED)


def finger_speed_to_gripper(dq: float | np.ndarray) -> np.ndarray:
    """Finger slide speed (m/s) -> normalised gripper speed (1/s)."""
    return np.asarray(dq, dtype=np.float64) / (FINGER_OPEN - FINGER_CLOSED)


def arm_mount(side: str) -> np.ndarray:
    """Position of an arm mount in the base frame (m)."""
    y = ARM_SPACING / 2 if side == "left" else -ARM_SPACING / 2
    return np.array([ARM_MOUNT_X, y, TABLE_HEIGHT])


def aloha_to_base(x: float, y: float, z: float = 0.0) -> np.ndarray:
    """Map a point of the static ALOHA table layout into the parked robot's base frame (module docstring)."""
    return np.array([ARM_MOUNT_X + ALOHA_REACH + (y - 0.5), -x, TABLE_HEIGHT + z])


def base_to_world(base_pose: Vec, p: Vec) -> np.ndarray:
    """A point given in the base frame at ``base_pose`` (x, y, theta) -> world frame."""
    x, y, th = (float(v) for v in base_pose)
    px, py, pz = (float(v) for v in p)
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * px - s * py, y + s * px + c * py, pz])


def world_to_base(base_pose: Vec, p: Vec) -> np.ndarray:
    """A world point -> the base frame at ``base_pose`` (x, y, theta)."""
    x, y, th = (float(v) for v in base_pose)
    dx, dy = float(p[0]) - x, float(p[1]) - y
    c, s = math.cos(th), math.sin(th)
    return np.array([c * dx + s * dy, -s * dx + c * dy, float(p[2])])


def _f(values: Vec) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def look_at_xyaxes(pos: Vec, target: Vec, up: Vec = (0, 0, 1)) -> str:
    """MJCF ``xyaxes`` of a camera at ``pos`` looking at ``target`` (MuJoCo cameras look along -z)."""
    p, t, u = (np.asarray(v, dtype=np.float64) for v in (pos, target, up))
    forward = t - p
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, u)
    if np.linalg.norm(right) < 1e-9:
        right = np.cross(forward, np.array([1.0, 0.0, 0.0]))
    right /= np.linalg.norm(right)
    upv = np.cross(right, forward)
    return _f([*right, *upv])


def _rod_inertia(mass: float, length: float, radius: float, axis: int) -> list[float]:
    """Diagonal inertia of a solid rod along ``axis`` (0 x, 1 y, 2 z)."""
    along = 0.5 * mass * radius**2
    across = mass * (length**2 / 12 + radius**2 / 4)
    out = [across, across, across]
    out[axis] = along
    return out


@dataclass
class Scene:
    """What a task adds to the model: MJCF fragments for the world body, assets, sensors, contacts.

    Fragments are plain MJCF strings. Helpers cover the common props; positions are world
    coordinates (the robot starts at the world origin facing +x, so base frame = world frame
    at reset).
    """

    worldbody: list[str] = field(default_factory=list)
    assets: list[str] = field(default_factory=list)
    sensors: list[str] = field(default_factory=list)
    contacts: list[str] = field(default_factory=list)

    def add(self, xml: str) -> None:
        """Add a raw ``<body>``/``<geom>``/``<site>`` fragment to the world body."""
        self.worldbody.append(xml)

    def add_table(
        self,
        name: str,
        center: Vec,
        half_size: Vec,
        height: float = TABLE_HEIGHT,
        rgba: str = "0.55 0.42 0.3 1",
    ) -> None:
        """A static table: a top slab whose surface is at ``height`` plus four legs."""
        cx, cy = float(center[0]), float(center[1])
        hx, hy = float(half_size[0]), float(half_size[1])
        top = 0.02
        leg = (height - 2 * top) / 2
        legs = "".join(
            f'<geom type="box" size="0.025 0.025 {leg:.4g}" pos="{sx * (hx - 0.04):.4g} {sy * (hy - 0.04):.4g} '
            f'{leg:.4g}" rgba="0.3 0.3 0.3 1" contype="{STATIC}" conaffinity="{OBJECT | LINK | PAD}"/>'
            for sx in (-1, 1)
            for sy in (-1, 1)
        )
        self.worldbody.append(
            f'<body name="{name}" pos="{cx:.6g} {cy:.6g} 0">'
            f'<geom name="{name}_top" type="box" size="{hx:.6g} {hy:.6g} {top}" pos="0 0 {height - top:.6g}" '
            f'rgba="{rgba}" contype="{STATIC}" conaffinity="{OBJECT | LINK | PAD}" friction="1 0.005 0.0001"/>'
            f"{legs}</body>"
        )

    def add_free_box(
        self,
        name: str,
        pos: Vec,
        half_size: Vec,
        mass: float,
        rgba: str = "1 0 0 1",
        friction: str = "1 0.005 0.0001",
    ) -> None:
        """A loose box with a free joint named ``<name>_joint`` (its pose appears in SimState)."""
        self.worldbody.append(
            f'<body name="{name}" pos="{_f(pos)}"><freejoint name="{name}_joint"/>'
            f'<geom name="{name}" type="box" size="{_f(half_size)}" mass="{mass:.6g}" rgba="{rgba}" '
            f'friction="{friction}" condim="4" contype="{OBJECT}" conaffinity="{STATIC | OBJECT | LINK | PAD}"/></body>'
        )

    def add_static_box(self, name: str, pos: Vec, half_size: Vec, rgba: str = "0.5 0.5 0.5 1") -> None:
        """A fixed box of scenery (walls, bins, shelves)."""
        self.worldbody.append(
            f'<geom name="{name}" type="box" pos="{_f(pos)}" size="{_f(half_size)}" rgba="{rgba}" '
            f'contype="{STATIC}" conaffinity="{OBJECT | LINK | PAD}"/>'
        )


def _arm_xml(side: str) -> str:
    """The MJCF of one ViperX-300 arm, rooted at its mount on the base."""
    mount = arm_mount(side)
    p = f"{side}_"
    link_col = f'contype="{LINK}" conaffinity="{STATIC | OBJECT}"'
    vis = 'contype="0" conaffinity="0"'
    shapes: dict[str, str] = {
        "shoulder_link": f'<geom type="cylinder" size="0.045 0.03" pos="0 0 0.01" rgba="0.15 0.15 0.15 1" {link_col}/>',
        "upper_arm_link": f'<geom type="capsule" fromto="0 0 0 0.05955 0 0.3" size="0.03" rgba="0.2 0.2 0.2 1" {link_col}/>',
        "upper_forearm_link": f'<geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.025" rgba="0.2 0.2 0.2 1" {link_col}/>',
        "lower_forearm_link": f'<geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.022" rgba="0.15 0.15 0.15 1" {link_col}/>',
        "wrist_link": f'<geom type="capsule" fromto="0 0 0 0.05 0 0" size="0.02" rgba="0.2 0.2 0.2 1" {link_col}/>',
        "gripper_link": (
            f'<geom type="box" size="0.02 0.06 0.02" pos="0.045 0 0" rgba="0.1 0.1 0.1 1" {link_col}/>'
            f'<site name="{p}imu" pos="0.02 0 0" size="0.008" rgba="0 1 0 1" group="4"/>'
            f'<site name="{p}grip" pos="{GRIP_SITE_X:.6g} 0 0" size="0.006" rgba="1 1 0 1" group="4"/>'
            f'<camera name="cam_{side}_wrist" pos="-0.1 0 0.16" '
            f'xyaxes="{look_at_xyaxes((-0.1, 0, 0.16), (GRIP_SITE_X + 0.15, 0, 0), up=(1, 0, 0))}" '
            f'fovy="{WRIST_CAMERA_FOVY}"/>'
        ),
    }
    lengths = {
        "shoulder_link": (0.05, 2),
        "upper_arm_link": (0.3, 2),
        "upper_forearm_link": (0.2, 0),
        "lower_forearm_link": (0.1, 0),
        "wrist_link": (0.07, 0),
        "gripper_link": (0.08, 0),
    }
    centres = {
        "shoulder_link": (0, 0, 0.01),
        "upper_arm_link": (0.03, 0, 0.15),
        "upper_forearm_link": (0.1, 0, 0),
        "lower_forearm_link": (0.05, 0, 0),
        "wrist_link": (0.035, 0, 0),
        "gripper_link": (0.045, 0, 0),
    }

    def joint(link: LinkSpec, slide: bool = False) -> str:
        kind = ' type="slide"' if slide else ""
        return (
            f'<joint name="{p}{link.joint}"{kind} axis="{_f(link.axis)}" range="{_f(link.range)}" limited="true" '
            f'frictionloss="{link.frictionloss:.6g}"/>'
        )

    fingers = ""
    for k, finger in enumerate(FINGERS):
        inward = -1.0 if k == 0 else 1.0
        fingers += (
            f'<body name="{p}{finger.body}" pos="{_f(finger.pos)}">'
            f'<inertial pos="{PAD_X} 0 0" mass="{finger.mass}" diaginertia="1e-5 1e-5 1e-5"/>'
            f"{joint(finger, slide=True)}"
            f'<geom type="box" size="0.025 0.004 0.014" pos="{PAD_X - 0.005} 0 0" rgba="0.3 0.3 0.3 1" {vis}/>'
            f'<geom name="{p}{finger.body}_pad" type="box" size="{_f(PAD_HALF)}" '
            f'pos="{PAD_X} {inward * PAD_INSET:.6g} 0" rgba="0.9 0.9 0.9 1" contype="{PAD}" '
            f'conaffinity="{STATIC | OBJECT}" condim="4" friction="1 0.005 0.0001" solimp="2 1 0.01" solref="0.01 1"/>'
            "</body>"
        )

    xml = ""
    for link in reversed(ARM_CHAIN):
        length, axis = lengths[link.body]
        inertia = _rod_inertia(link.mass, length, 0.03, axis)
        inner = fingers if link.body == "gripper_link" else xml
        xml = (
            f'<body name="{p}{link.body}" pos="{_f(link.pos)}">'
            f'<inertial pos="{_f(centres[link.body])}" mass="{link.mass}" diaginertia="{_f(inertia)}"/>'
            f"{joint(link)}{shapes[link.body]}{inner}</body>"
        )
    return (
        f'<body name="{p}base_link" pos="{_f(mount)}">'
        f'<geom type="cylinder" size="0.05 0.0395" pos="0 0 0.0395" rgba="0.1 0.1 0.1 1" {vis}/>{xml}</body>'
    )


def _actuators_xml() -> str:
    out = []
    for side in SIDES:
        for link in (*ARM_CHAIN, *FINGERS):
            force = (
                f' forcelimited="true" forcerange="{-link.forcerange:.6g} {link.forcerange:.6g}"'
                if link.forcerange is not None
                else ""
            )
            out.append(
                f'<position name="{side}_{link.joint}" joint="{side}_{link.joint}" kp="{link.kp:.6g}" '
                f'ctrllimited="true" ctrlrange="{_f(link.range)}"{force}/>'
            )
    return "".join(out)


def _sensors_xml() -> str:
    out = []
    for side in SIDES:
        out.append(f'<framequat name="{side}_imu_quat" objtype="site" objname="{side}_imu"/>')
        out.append(f'<gyro name="{side}_imu_gyro" site="{side}_imu"/>')
        out.append(f'<accelerometer name="{side}_imu_acc" site="{side}_imu"/>')
    return "".join(out)


CAM_HIGH_POS = (0.0, 0.0, 1.55)
"""cam_high on the mast, base frame (m)."""
CAM_HIGH_TARGET = (ARM_MOUNT_X + ALOHA_REACH, 0.0, TABLE_HEIGHT)


def _base_xml() -> str:
    vis = 'contype="0" conaffinity="0"'
    hx, hy = BASE_HALF
    wheels = "".join(
        f'<geom type="cylinder" size="{WHEEL_RADIUS} 0.04" pos="{x:.3g} {y:.3g} {WHEEL_RADIUS}" '
        f'quat="0.7071068 0.7071068 0 0" rgba="0.05 0.05 0.05 1" {vis}/>'
        for x in (-0.2, 0.2)
        for y in (-WHEEL_TRACK / 2, WHEEL_TRACK / 2)
    )
    frame_h = (TABLE_HEIGHT - 0.2) / 2
    return (
        '<body name="base" pos="0 0 0">'
        '<joint name="base_x" type="slide" axis="1 0 0" armature="1000" damping="0"/>'
        '<joint name="base_y" type="slide" axis="0 1 0" armature="1000" damping="0"/>'
        '<joint name="base_yaw" type="hinge" axis="0 0 1" armature="1000" damping="0"/>'
        '<inertial pos="0 0 0.2" mass="30" diaginertia="2 2 2"/>'
        f'<geom name="chassis" type="box" size="{hx} {hy} 0.08" pos="0 0 0.16" rgba="0.85 0.85 0.85 1" {vis}/>'
        f"{wheels}"
        f'<geom type="box" size="0.03 0.03 {frame_h:.4g}" pos="{ARM_MOUNT_X} 0 {0.2 + frame_h:.4g}" rgba="0.4 0.4 0.4 1" {vis}/>'
        f'<geom type="box" size="0.06 {ARM_SPACING / 2 + 0.06:.4g} 0.01" pos="{ARM_MOUNT_X} 0 {TABLE_HEIGHT - 0.01:.4g}" '
        f'rgba="0.4 0.4 0.4 1" {vis}/>'
        f'<geom type="box" size="0.02 0.02 0.75" pos="{CAM_HIGH_POS[0] - 0.05:.4g} 0 0.9" rgba="0.4 0.4 0.4 1" {vis}/>'
        f'<camera name="cam_high" pos="{_f(CAM_HIGH_POS)}" xyaxes="{look_at_xyaxes(CAM_HIGH_POS, CAM_HIGH_TARGET)}" '
        f'fovy="{CAM_HIGH_FOVY}"/>'
        f"{_arm_xml('left')}{_arm_xml('right')}"
        "</body>"
    )


def build_mjcf(scene: Scene | None = None, name: str = "robomatch") -> str:
    """The complete MJCF (robot plus the task's ``scene``) as a string."""
    scene = scene or Scene()
    return (
        f'<mujoco model="{name}">'
        '<compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{TIMESTEP}"/>'
        '<visual><global offwidth="640" offheight="480"/><quality shadowsize="0" offsamples="0"/>'
        '<headlight ambient="0.4 0.4 0.4" diffuse="0.6 0.6 0.6"/></visual>'
        "<asset>"
        '<texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.8 0.8 0.8" rgb2="0.7 0.7 0.7"/>'
        '<material name="grid" texture="grid" texrepeat="8 8"/>'
        f"{''.join(scene.assets)}</asset>"
        "<worldbody>"
        f'<geom name="floor" type="plane" size="10 10 1" material="grid" contype="{STATIC}" '
        f'conaffinity="{OBJECT | LINK | PAD}"/>'
        '<light pos="0 0 4" dir="0 0 -1" directional="true" castshadow="false"/>'
        f"{_base_xml()}{''.join(scene.worldbody)}"
        "</worldbody>"
        f"<actuator>{_actuators_xml()}</actuator>"
        f"<sensor>{_sensors_xml()}{''.join(scene.sensors)}</sensor>"
        f"{'<contact>' + ''.join(scene.contacts) + '</contact>' if scene.contacts else ''}"
        "</mujoco>"
    )


def build_model(scene_hook: Callable[[Scene], None] | None = None) -> mujoco.MjModel:
    """Compile the robot plus whatever ``scene_hook`` adds (a task's ``add_to_scene``).

    After compiling, every arm joint gets ``JOINT_ARMATURE`` (the MJCF of :func:`build_mjcf` has none).
    """
    import mujoco

    scene = Scene()
    if scene_hook is not None:
        scene_hook(scene)
    model = mujoco.MjModel.from_xml_string(build_mjcf(scene))
    # Armature after compiling, not in the MJCF: the compiler derives the softness of the joint
    # friction-loss and limit constraints from each DOF's inverse inertia at qpos0 (dof_invweight0;
    # wrist_rotate's falls from 1.2e4 to 20 with armature 0.05 in the MJCF). That would turn
    # FACTS.md's friction losses (30-60 N m, more than kp 10-50 delivers near the target) into
    # friction that holds the wrist (0.19 of a 1 rad ramp followed, against 0.99), and the
    # transfer_cube, insertion and deliver_tool experts fail every episode. Set here, the armature
    # adds inertia to the dynamics only and the constraints stay as they were.
    arm_dofs = [int(model.joint(f"{side}_{j}").dofadr[0]) for side in SIDES for j in ARM_JOINT_NAMES]
    model.dof_armature[arm_dofs] = JOINT_ARMATURE
    return model


def start_qpos_arm() -> np.ndarray:
    """One arm's 8 joint positions at the start pose (6 joints, left and right finger slides; open)."""
    return np.array([*START_ARM_JOINTS, FINGER_OPEN, -FINGER_OPEN])
