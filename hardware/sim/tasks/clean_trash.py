"""Clean Trash (RoboMatch paper, Table III): grasp a piece of trash, drive to a bin, drop it, come back.

Layout. The robot starts at the world origin facing +x, parked at a table whose surface is at
the arms' mount height. A light box of trash lies on the right arm's side of the table
(base-frame x in [0.55, 0.68], y in [-0.20, -0.05], any yaw in +-45 deg). A bin (open box,
0.36 x 0.36 m inside, 0.45 m high) stands on the floor 1.6-2.2 m away, behind the robot on its
left (bearing 100-160 deg), so the base must turn and drive. Always the left: at the start no
camera sees the bin (it comes into cam_high's view after the base has turned ~60 deg towards
it), so a bin on either side would leave a learned policy nothing to choose its turn by.

Subtasks and stages (the predicates read ``SimState`` only):

- ``grasp_trash`` / Grasp: both right finger pads touch the trash and it is 5 cm above the table.
- ``move_to_bin`` / Move: the trash is held above the bin's opening and the base has (almost) stopped.
- ``throw_trash`` / Throw: the trash lies inside the bin and no finger touches it.
- ``return_to_start`` / Back: Throw holds and the base is within 10 cm and 0.2 rad of its start pose.

The expert uses the right arm and the base; episodes take about 800-1000 control steps (16-20 s).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import Action, FloatArray, Observation, SimState
from hardware.sim import model as rm
from hardware.sim.ik import ArmKinematics, top_down_quat
from hardware.sim.motion import BaseGoTo, JointPlayer, wrap
from hardware.sim.tasks.base import Stage, Subtask, SubtaskController, Task

if TYPE_CHECKING:
    import mujoco

TRASH_HALF = (0.02, 0.02, 0.03)
TRASH_MASS = 0.03
BIN_INNER_HALF = 0.18
BIN_HEIGHT = 0.45
BIN_WALL = 0.01
TABLE_CENTER = (rm.TABLE_EDGE_X + 0.3, 0.0)
TABLE_HALF = (0.3, 0.55)
START_POSE = (0.0, 0.0, 0.0)
BACK_POS_TOL = 0.10
BACK_YAW_TOL = 0.2
BIN_BEARING_DEG = (100.0, 160.0)
"""The bin's bearing from the start pose (deg, counter-clockwise: the robot's left)."""
CARRY_BASE = (0.50, -0.30, 1.05)
"""Where the right grip site is carried, base frame (m): high above table and bin rim."""
FINGER_BODIES = ("right_left_finger_link", "right_right_finger_link")


def _trash(state: SimState) -> FloatArray:
    return state.object_poses["trash"]


def held(state: SimState) -> bool:
    """Both right finger pads touch the trash."""
    return all(state.touching(f, "trash") for f in FINGER_BODIES)


def touched(state: SimState) -> bool:
    return any(state.touching(f, "trash") for f in FINGER_BODIES)


def lifted(state: SimState) -> bool:
    return bool(_trash(state)[2] > rm.TABLE_HEIGHT + TRASH_HALF[2] + 0.05)


def above_bin(state: SimState) -> bool:
    """The trash is over the bin opening (horizontally inside, with a margin) and higher than the rim."""
    p = _trash(state)
    b = np.asarray(state.extras["bin_pos"])
    margin = BIN_INNER_HALF - 0.06
    return bool(abs(p[0] - b[0]) < margin and abs(p[1] - b[1]) < margin and p[2] > BIN_HEIGHT + 0.02)


def in_bin(state: SimState) -> bool:
    """The trash lies inside the bin (below the rim, within its walls) and no finger touches it."""
    p = _trash(state)
    b = np.asarray(state.extras["bin_pos"])
    inside = abs(p[0] - b[0]) < BIN_INNER_HALF and abs(p[1] - b[1]) < BIN_INNER_HALF and p[2] < BIN_HEIGHT
    return bool(inside and not touched(state))


def base_home(state: SimState) -> bool:
    pose = np.asarray(state.extras["base_pose"])
    start = np.asarray(state.extras["start_pose"])
    return bool(
        math.hypot(pose[0] - start[0], pose[1] - start[1]) < BACK_POS_TOL
        and abs(wrap(pose[2] - start[2])) < BACK_YAW_TOL
    )


def grasp_done(state: SimState) -> bool:
    return held(state) and lifted(state)


def base_stopped(state: SimState) -> bool:
    v, w = np.asarray(state.extras["base_vel"])
    return bool(abs(v) < 0.05 and abs(w) < 0.1)


def move_done(state: SimState) -> bool:
    return held(state) and above_bin(state) and base_stopped(state)


def back_done(state: SimState) -> bool:
    return in_bin(state) and base_home(state)


class CleanTrash(Task):
    """Grasp, Move, Throw, Back."""

    name = "clean_trash"
    description = "Pick up a piece of trash from the table, drive to the bin, drop it in, and drive back."
    instruction = "Clean up the trash on the table: throw it into the bin and come back."
    max_steps = 1500

    def stages(self) -> list[Stage]:
        return [
            Stage("Grasp", grasp_done, "grasp_trash"),
            Stage("Move", move_done, "move_to_bin"),
            Stage("Throw", in_bin, "throw_trash"),
            Stage("Back", back_done, "return_to_start"),
        ]

    def subtasks(self) -> list[Subtask]:
        return [
            Subtask(
                "grasp_trash",
                "Grasp the trash on the table with the right gripper and lift it.",
                grasp_done,
                "right",
                10.0,
            ),
            Subtask(
                "move_to_bin", "Drive the base to the bin while holding the trash above it.", move_done, "all", 20.0
            ),
            Subtask("throw_trash", "Drop the held trash into the bin.", in_bin, "right", 8.0),
            Subtask("return_to_start", "Drive the base back to where it started.", base_home, "all", 20.0),
        ]

    def add_to_scene(self, spec: Any) -> None:
        scene: rm.Scene = spec
        scene.add_table("table", TABLE_CENTER, TABLE_HALF)
        scene.add_free_box(
            "trash", (0.6, -0.1, rm.TABLE_HEIGHT + TRASH_HALF[2]), TRASH_HALF, TRASH_MASS, rgba="0.2 0.6 0.2 1"
        )
        h, w = BIN_INNER_HALF, BIN_WALL
        col = f'contype="{rm.STATIC}" conaffinity="{rm.OBJECT | rm.LINK | rm.PAD}" rgba="0.2 0.3 0.7 1"'
        walls = (
            f'<geom name="bin_floor" type="box" size="{h + w} {h + w} {w}" pos="0 0 {w}" {col}/>'
            f'<geom type="box" size="{w} {h + w} {BIN_HEIGHT / 2}" pos="{h + w} 0 {BIN_HEIGHT / 2}" {col}/>'
            f'<geom type="box" size="{w} {h + w} {BIN_HEIGHT / 2}" pos="{-(h + w)} 0 {BIN_HEIGHT / 2}" {col}/>'
            f'<geom type="box" size="{h + w} {w} {BIN_HEIGHT / 2}" pos="0 {h + w} {BIN_HEIGHT / 2}" {col}/>'
            f'<geom type="box" size="{h + w} {w} {BIN_HEIGHT / 2}" pos="0 {-(h + w)} {BIN_HEIGHT / 2}" {col}/>'
        )
        scene.add(f'<body name="bin" mocap="true" pos="-0.5 2 0">{walls}</body>')

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        x = rng.uniform(0.55, 0.68)
        y = rng.uniform(-0.20, -0.05)
        yaw = rng.uniform(-math.pi / 4, math.pi / 4)
        adr = int(model.joint("trash_joint").qposadr[0])
        data.qpos[adr : adr + 3] = (x, y, rm.TABLE_HEIGHT + TRASH_HALF[2])
        data.qpos[adr + 3 : adr + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        r = rng.uniform(1.6, 2.2)
        bearing = rng.uniform(math.radians(BIN_BEARING_DEG[0]), math.radians(BIN_BEARING_DEG[1]))
        mocap = int(model.body("bin").mocapid[0])
        data.mocap_pos[mocap] = (r * math.cos(bearing), r * math.sin(bearing), 0.0)

    def sim_extras(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        return {
            "bin_pos": np.array(data.mocap_pos[int(model.body("bin").mocapid[0])]),
            "bin_inner_half": BIN_INNER_HALF,
            "bin_height": BIN_HEIGHT,
            "start_pose": np.array(START_POSE),
            "table_height": rm.TABLE_HEIGHT,
        }

    def controllers(self) -> dict[str, SubtaskController]:
        kin = ArmKinematics()
        return {
            "grasp_trash": GraspTrash(kin),
            "move_to_bin": MoveToBin(kin),
            "throw_trash": ThrowTrash(kin),
            "return_to_start": ReturnToStart(kin),
        }


def _arm(obs: Observation, side: str) -> FloatArray:
    k = 0 if side == "left" else 7
    return np.asarray(obs.qpos[k : k + 6], dtype=np.float64).copy()


def _action(left: FloatArray, left_grip: float, right: FloatArray, right_grip: float, base: FloatArray) -> Action:
    return Action(qpos=np.concatenate([left, [left_grip], right, [right_grip]]), base_vel=base)


def carry_joints(kin: ArmKinematics, q_init: FloatArray) -> FloatArray:
    """Right-arm joints of the carry pose (grip site at ``CARRY_BASE``, pointing down)."""
    return kin.solve("right", CARRY_BASE, top_down_quat(0.0), q_init=q_init, frame="base").q


def _grasp_yaw(trash_quat: FloatArray, base_yaw: float) -> float:
    """Gripper yaw that closes on two opposite faces of the (square) trash, nearest the base heading."""
    w, x, y, z = trash_quat
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    rel = wrap(yaw - base_yaw)
    rel = (rel + math.pi / 4) % (math.pi / 2) - math.pi / 4
    return base_yaw + rel


class GraspTrash(SubtaskController):
    """Right arm: above the trash, down, close, lift to the carry pose."""

    def __init__(self, kin: ArmKinematics) -> None:
        self.kin = kin
        self.reset()

    def reset(self) -> None:
        self._player: JointPlayer | None = None
        self._left = np.array(rm.START_ARM_JOINTS)
        self._grip_schedule: list[float] = []

    def _plan(self, obs: Observation) -> None:
        assert obs.sim is not None
        pose = obs.base_pose
        q0 = _arm(obs, "right")
        self._left = _arm(obs, "left")
        trash = obs.sim.object_poses["trash"]
        quat = top_down_quat(_grasp_yaw(trash[3:], float(pose[2])))
        p = trash[:3].copy()
        above = p + np.array([0, 0, 0.12])
        grasp = p + np.array([0, 0, -0.005])
        q_above = self.kin.solve("right", above, quat, q_init=q0, base_pose=pose).q
        q_grasp = self.kin.solve("right", grasp, quat, q_init=q_above, base_pose=pose).q
        q_lift = self.kin.solve("right", p + np.array([0, 0, 0.15]), quat, q_init=q_grasp, base_pose=pose).q
        q_carry = carry_joints(self.kin, q_lift)
        player = JointPlayer(q0)
        holding = all(obs.sim.touching(f, "trash") for f in FINGER_BODIES)
        schedule: list[float] = []
        if not holding:
            if obs.sim.extras["gripper"]["right"] < 0.9:
                player.hold(15)  # open before moving
            player.go(q_above, max_speed=1.5)
            player.go(q_grasp, max_speed=0.8)
            schedule = [1.0] * player.pending
            player.hold(15)
        player.go(q_lift, max_speed=0.8)
        player.go(q_carry, max_speed=1.0)
        self._player = player
        # Gripper: open until at the bottom, then closed for good.
        self._grip_schedule = schedule

    def act(self, obs: Observation) -> Action:
        if self._player is None or self._player.idle:
            # First call, or the plan ran out without the subtask being done: (re)plan from here.
            self._plan(obs)
        assert self._player is not None
        q = self._player.next()
        grip = self._grip_schedule.pop(0) if self._grip_schedule else 0.0
        return _action(self._left, 1.0, q, grip, np.zeros(2))


def bin_goal(obs: Observation, grip_base: FloatArray) -> FloatArray:
    """Base pose (x, y, theta) that puts a grip site at ``grip_base`` (base frame) over the bin centre.

    The heading is chosen to equal the bearing from the base's current position to the goal
    position, so the base turns once, drives straight, and needs no final turn.
    """
    assert obs.sim is not None
    b = np.asarray(obs.sim.extras["bin_pos"])
    x, y = float(obs.base_pose[0]), float(obs.base_pose[1])
    th = math.atan2(b[1] - y, b[0] - x)
    gx, gy = x, y
    for _ in range(20):
        c, s = math.cos(th), math.sin(th)
        gx = b[0] - (c * grip_base[0] - s * grip_base[1])
        gy = b[1] - (s * grip_base[0] + c * grip_base[1])
        if math.hypot(gx - x, gy - y) < 0.05:
            break  # already (almost) there: keep the bearing to the bin
        th_new = math.atan2(gy - y, gx - x)
        if abs(wrap(th_new - th)) < 1e-6:
            break
        th = th_new
    return np.array([gx, gy, th])


class MoveToBin(SubtaskController):
    """Base: hold the arms (gripper closed), drive so the held trash hangs over the bin."""

    def __init__(self, kin: ArmKinematics) -> None:
        self.kin = kin
        self.reset()

    def reset(self) -> None:
        self._drive: BaseGoTo | None = None
        self._left = np.array(rm.START_ARM_JOINTS)
        self._right = np.array(rm.START_ARM_JOINTS)
        self._player: JointPlayer | None = None

    def act(self, obs: Observation) -> Action:
        assert obs.sim is not None
        if self._drive is None:
            self._left = _arm(obs, "left")
            q0 = _arm(obs, "right")
            q_carry = carry_joints(self.kin, q0)
            self._player = JointPlayer(q0)
            self._player.go(q_carry, max_speed=1.0)
            grip_base, _ = self.kin.fk("right", q_carry)
            self._drive = BaseGoTo(bin_goal(obs, grip_base), pos_tol=0.01, yaw_tol=0.02)
        assert self._player is not None
        q = self._player.next()
        # Drive once the trash is well clear of the table (the arm finishes rising on the way).
        clear = obs.sim.object_poses["trash"][2] > rm.TABLE_HEIGHT + 0.08
        base = self._drive.step(obs.base_pose) if clear or self._player.idle else np.zeros(2)
        return _action(self._left, 1.0, q, 0.0, base)


class ThrowTrash(SubtaskController):
    """Brake the base to a stop, then hold the trash over the bin centre just above the rim and open."""

    def __init__(self, kin: ArmKinematics) -> None:
        self.kin = kin
        self.reset()

    def reset(self) -> None:
        self._player: JointPlayer | None = None
        self._left: FloatArray | None = None
        self._hold: FloatArray | None = None
        self._grip: list[float] = []
        self._brake = np.zeros(2)
        self._braking = True

    def _plan(self, obs: Observation) -> None:
        assert obs.sim is not None
        q0 = _arm(obs, "right")
        b = np.asarray(obs.sim.extras["bin_pos"])
        grip = np.asarray(obs.sim.extras["grip_pos"]["right"])
        near = abs(grip[0] - b[0]) < 0.3 and abs(grip[1] - b[1]) < 0.3
        # Over the bin centre if it is within reach of where the gripper is; else drop where it is.
        drop = np.array([b[0], b[1], BIN_HEIGHT + 0.3]) if near else grip
        quat = top_down_quat(float(obs.base_pose[2]))
        q_drop = self.kin.solve("right", drop, quat, q_init=q0, base_pose=obs.base_pose).q
        player = JointPlayer(q0)
        player.go(q_drop, max_speed=1.0)
        closed = [0.0] * (player.pending + 5)
        player.hold(35)
        player.go(q0, max_speed=1.0)
        self._player = player
        self._grip = closed

    def act(self, obs: Observation) -> Action:
        assert obs.sim is not None
        if self._left is None:
            self._left = _arm(obs, "left")
            self._hold = _arm(obs, "right")
            self._brake = obs.base_vel.copy()
        assert self._hold is not None
        self._brake = np.sign(self._brake) * np.maximum(np.abs(self._brake) - np.array([0.012, 0.03]), 0.0)
        if self._braking:
            self._braking = bool(np.any(np.abs(self._brake) > 0) or np.any(np.abs(obs.base_vel) > 0))
            if self._braking:
                return _action(self._left, 1.0, self._hold, 0.0, self._brake)
        if self._player is None or self._player.idle:
            self._plan(obs)
        assert self._player is not None
        q = self._player.next()
        grip_cmd = self._grip.pop(0) if self._grip else 1.0
        return _action(self._left, 1.0, q, grip_cmd, np.zeros(2))


class ReturnToStart(SubtaskController):
    """Base back to the start pose; arms back to the start pose on the way (grippers open)."""

    def __init__(self, kin: ArmKinematics) -> None:
        self.kin = kin
        self.reset()

    def reset(self) -> None:
        self._drive: BaseGoTo | None = None
        self._left: JointPlayer | None = None
        self._right: JointPlayer | None = None

    def act(self, obs: Observation) -> Action:
        assert obs.sim is not None
        if self._drive is None:
            start = np.asarray(obs.sim.extras["start_pose"], dtype=np.float64)
            self._drive = BaseGoTo(start, pos_tol=0.02, yaw_tol=0.03, allow_reverse=True)
            self._left = JointPlayer(_arm(obs, "left"))
            self._right = JointPlayer(_arm(obs, "right"))
            # Lift clear of the bin first (carry pose), then the start pose.
            q_carry = carry_joints(self.kin, _arm(obs, "right"))
            self._right.go(q_carry, max_speed=1.0)
            self._right.go(rm.START_ARM_JOINTS, max_speed=1.0)
            self._left.go(rm.START_ARM_JOINTS, max_speed=1.0)
        assert self._left is not None and self._right is not None
        ql, qr = self._left.next(), self._right.next()
        base = self._drive.step(obs.base_pose)
        return _action(ql, 1.0, qr, 1.0, base)
