"""Insertion (ALOHA): the right arm picks up a peg, the left a socket, and the peg goes into the socket.

Layout. ALOHA's static table layout mapped onto the parked mobile robot by
``hardware.sim.model.aloha_to_base`` (ALOHA's depth y -> forward, ALOHA's x -> rightward): the
robot stands at the world origin facing +x and the table surface is at the arm mounts' height.
ALOHA's objects lie along its x axis, the line between its arms; here that axis is the robot's
lateral (y) axis, so the peg and the socket lie across the table pointing at each other.

- Red peg: a box of half-size 0.06 x 0.01 x 0.01 (long axis across the robot), 0.05 kg,
  spawned at ALOHA x in [0.1, 0.2], y in [0.4, 0.6]: base-frame x in [0.50, 0.70],
  y in [-0.20, -0.10] (the right arm's side).
- Blue socket: a tube of four plates (top and bottom 0.06 x 0.018 x 0.002 at z +-0.02, sides
  0.06 x 0.002 x 0.018 at +-0.02 across), open at both ends, 0.05 kg, with a ``pin`` body
  (0.04 x 0.01 x 0.01) inside it, spawned at ALOHA x in [-0.2, -0.1], y in [0.4, 0.6]:
  base-frame x in [0.50, 0.70], y in [0.10, 0.20] (the left arm's side). As in ALOHA the pin is
  a sensor that exerts no force: it collides with nothing, and the task reports the peg-pin
  signed distance in ``SimState.extras["peg_pin_distance"]`` (MuJoCo's geom distance), so the
  peg touches it once it is about 2 cm deep in the socket.

Stages (predicates on ``SimState`` contacts and poses; ALOHA's four reward stages):

1. ``touch_both``: a right finger touches the peg and a left finger the socket.
2. ``lift_both``: both touched and both off the table (no table contact and clearly above it).
3. ``peg_in_socket``: the peg touches the socket, or its tip is inside the socket's opening
   (a clean insertion need not touch the walls), and neither is on the table.
4. ``pin_touched`` (success): the peg touches the pin (their signed distance is <= 0).

Subtasks: ``grasp_peg_and_socket`` (both arms grasp and lift; done = stage 2) and
``insert_peg`` (done = stage 4). The expert grasps both objects top-down near their outer ends,
brings the socket's mouth to a point above the table's centre line, lines the peg's tip up
with the mouth from the privileged poses, and pushes it in along the socket's axis. An
episode takes about 265 control steps (ALOHA: 400).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import FloatArray, SimState
from hardware.sim import model as rm
from hardware.sim.tasks.base import Stage, Subtask, SubtaskController, Task
from hardware.sim.tasks.expert import (
    CLOSED,
    OPEN,
    Ctx,
    ExpertController,
    Grip,
    Line,
    Move,
    Phase,
    Servo,
    Wait,
    box_finger_axis,
    down_quat,
    quat_to_mat,
)
from hardware.sim.tasks.transfer_cube import (
    LEFT_FINGERS,
    RIGHT_FINGERS,
    TABLE,
    TABLE_CENTER,
    TABLE_HALF,
    off_table,
    touching_any,
)

if TYPE_CHECKING:
    import mujoco

PEG = "peg"
SOCKET = "socket"
PIN = "pin"
PEG_HALF = (0.01, 0.06, 0.01)
"""Peg half sizes in the base frame (long axis along y)."""
PEG_MASS = 0.05
SOCKET_LENGTH = 0.06
"""Half length of the socket tube along its axis (m)."""
SOCKET_INNER = 0.018
"""Half width and half height of the socket's opening (m)."""
SOCKET_HALF_HEIGHT = 0.022
"""From the socket's centre to the bottom face of its bottom plate (m)."""
SOCKET_MASS = 0.05
PIN_HALF = (0.01, 0.04, 0.01)
PIN_DISTANCE = "peg_pin_distance"
"""``SimState.extras`` key: signed distance from the peg to the pin (m); <= 0 when they touch."""
PEG_SPAWN_ALOHA = ((0.1, 0.2), (0.4, 0.6))
SOCKET_SPAWN_ALOHA = ((-0.2, -0.1), (0.4, 0.6))

PEG_GRASP_OFFSET = 0.0
"""The peg is grasped this far from its centre towards its outer end (m): at the centre, so it cannot swing."""
SOCKET_GRASP_OFFSET = 0.03
"""The socket is grasped this far from its centre towards its outer end (m), clear of the peg."""
MOUTH = np.array([0.56, -0.02, rm.TABLE_HEIGHT + 0.15])
"""Where the socket's mouth is held for the insertion, base frame (m)."""
PRE_INSERT = 0.03
"""The peg's tip waits this far in front of the mouth before going in (m)."""
INSERT_DEPTH = 0.035
"""How deep the tip is pushed past the mouth (the pin starts 0.02 in) (m)."""


def right_touch(state: SimState) -> bool:
    return touching_any(state, RIGHT_FINGERS, PEG)


def left_touch(state: SimState) -> bool:
    return touching_any(state, LEFT_FINGERS, SOCKET)


def touch_both(state: SimState) -> bool:
    return right_touch(state) and left_touch(state)


def both_off_table(state: SimState) -> bool:
    return off_table(state, PEG, PEG_HALF[2]) and off_table(state, SOCKET, SOCKET_HALF_HEIGHT)


def lift_both(state: SimState) -> bool:
    return touch_both(state) and both_off_table(state)


def tip_in_socket(state: SimState) -> bool:
    """The peg's tip is past the socket's mouth, inside its opening (object poses only)."""
    peg, socket = state.object_poses[PEG], state.object_poses[SOCKET]
    tip = peg[:3] + PEG_HALF[1] * quat_to_mat(peg[3:7])[:, 1]
    local = quat_to_mat(socket[3:7]).T @ (tip - socket[:3])
    return bool(
        abs(local[0]) < SOCKET_INNER and abs(local[2]) < SOCKET_INNER and -SOCKET_LENGTH < local[1] < SOCKET_LENGTH
    )


def peg_in_socket(state: SimState) -> bool:
    """The peg touches the socket or its tip is inside it, and neither is on the table."""
    return (state.touching(PEG, SOCKET) or tip_in_socket(state)) and both_off_table(state)


def pin_touched(state: SimState) -> bool:
    """The peg reaches the pin: their signed distance (``SimState.extras["peg_pin_distance"]``) is <= 0."""
    return float(state.extras.get(PIN_DISTANCE, np.inf)) <= 0.0


def spawn(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Seeded peg and socket centres (world = base frame at reset), from ALOHA's spawn boxes."""
    (px0, px1), (py0, py1) = PEG_SPAWN_ALOHA
    (sx0, sx1), (sy0, sy1) = SOCKET_SPAWN_ALOHA
    peg = rm.aloha_to_base(rng.uniform(px0, px1), rng.uniform(py0, py1), PEG_HALF[2])
    socket = rm.aloha_to_base(rng.uniform(sx0, sx1), rng.uniform(sy0, sy1), SOCKET_HALF_HEIGHT)
    return peg, socket


def _socket_xml(pos: FloatArray) -> str:
    plate = f'condim="4" friction="1 0.005 0.0001" contype="{rm.OBJECT}" conaffinity="{rm.STATIC | rm.OBJECT | rm.LINK | rm.PAD}"'
    m = SOCKET_MASS / 4
    blue = 'rgba="0.1 0.2 0.9 1"'
    length = SOCKET_LENGTH
    return (
        f'<body name="{SOCKET}" pos="{pos[0]:.6g} {pos[1]:.6g} {pos[2]:.6g}"><freejoint name="{SOCKET}_joint"/>'
        f'<geom name="socket_bottom" type="box" size="0.018 {length} 0.002" pos="0 0 -0.02" mass="{m}" {blue} {plate}/>'
        f'<geom name="socket_top" type="box" size="0.018 {length} 0.002" pos="0 0 0.02" mass="{m}" {blue} {plate}/>'
        f'<geom name="socket_side_a" type="box" size="0.002 {length} 0.018" pos="0.02 0 0" mass="{m}" {blue} {plate}/>'
        f'<geom name="socket_side_b" type="box" size="0.002 {length} 0.018" pos="-0.02 0 0" mass="{m}" {blue} {plate}/>'
        f'<body name="{PIN}"><geom name="{PIN}" type="box" size="{PIN_HALF[0]} {PIN_HALF[1]} {PIN_HALF[2]}" mass="0.001" '
        f'rgba="0.9 0.1 0.1 1" contype="0" conaffinity="0"/></body>'
        "</body>"
    )


# -- the expert ------------------------------------------------------------------------------


def across(pose: FloatArray) -> FloatArray:
    """A gripper pointing down with its fingers closing across a long object (along its local x)."""
    return down_quat(box_finger_axis(pose[3:7], axes=(0,)))


def _axis(pose: FloatArray) -> FloatArray:
    """The long axis (local y) of an object in world coordinates."""
    return quat_to_mat(pose[3:7])[:, 1]


def peg_tip(ctx: Ctx) -> FloatArray:
    """The peg's end that points at the socket (its local +y end)."""
    pose = ctx.object(PEG)
    return pose[:3] + PEG_HALF[1] * _axis(pose)


def socket_mouth(ctx: Ctx) -> tuple[FloatArray, FloatArray]:
    """The socket's opening that faces the peg (its local -y end) and the axis pointing into it."""
    pose = ctx.object(SOCKET)
    axis = _axis(pose)
    return pose[:3] - SOCKET_LENGTH * axis, axis


class GraspPegAndSocket(ExpertController):
    """Both arms at once: above the outer ends of peg and socket, down slowly, close, lift."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        def grasp_point(c: Ctx, name: str, offset: float, height: float) -> FloatArray:
            pose = c.object(name)
            p = pose[:3] + offset * _axis(pose)
            return np.array([p[0], p[1], rm.TABLE_HEIGHT + height])

        def above(name: str, offset: float) -> Any:
            return lambda c: (grasp_point(c, name, offset, 0.11), across(c.object(name)))

        def pinch(name: str, offset: float, height: float) -> Any:
            return lambda c: (grasp_point(c, name, offset, height), across(c.object(name)))

        def lift(side: str) -> Any:
            def goal(c: Ctx) -> tuple[FloatArray, FloatArray]:
                p, q = c.commanded_pose(side)
                return p + np.array([0.0, 0.0, 0.08]), q

            return goal

        return [
            Move(
                {"right": above(PEG, -PEG_GRASP_OFFSET), "left": above(SOCKET, SOCKET_GRASP_OFFSET)},
                grips={"right": OPEN, "left": OPEN},
                speed=0.35,
            ),
            Line(
                {"right": pinch(PEG, -PEG_GRASP_OFFSET, 0.026), "left": pinch(SOCKET, SOCKET_GRASP_OFFSET, 0.028)},
                speed=0.12,
            ),
            Grip({"right": CLOSED, "left": CLOSED}, ramp=12, hold=8),
            Line({"right": lift("right"), "left": lift("left")}, speed=0.1),
            Wait(20),
        ]


class InsertPeg(ExpertController):
    """Both arms: socket mouth to the meeting point, peg tip lined up in front of it, then pushed in."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        if not touch_both(ctx.obs.sim):
            return [Wait(25)]  # Nothing to insert: the grippers do not hold both objects.

        def socket_goal(c: Ctx) -> tuple[FloatArray, FloatArray]:
            grip, q = c.commanded_pose("left")
            mouth, _ = socket_mouth(c)
            return rm.base_to_world(c.base_pose, MOUTH) + (grip - mouth), q

        def peg_goal(c: Ctx) -> tuple[FloatArray, FloatArray]:
            grip, q = c.commanded_pose("right")
            target = rm.base_to_world(c.base_pose, MOUTH) - np.array([0.0, PRE_INSERT + 0.02, 0.0])
            return target + (grip - peg_tip(c)), q

        def align(c: Ctx) -> FloatArray:
            mouth, axis = socket_mouth(c)
            return mouth - PRE_INSERT * axis - peg_tip(c)

        def insert(c: Ctx) -> FloatArray:
            mouth, axis = socket_mouth(c)
            return mouth + INSERT_DEPTH * axis - peg_tip(c)

        return [
            Move({"right": peg_goal, "left": socket_goal}, speed=0.25),
            Wait(10),
            Servo("right", align, speed=0.05, tol=0.002, gain=0.3, max_steps=60),
            Servo("right", insert, speed=0.04, tol=0.002, gain=0.3, max_steps=120),
            Wait(30),
        ]


class Insertion(Task):
    """ALOHA's Insertion on the mobile RoboMatch (module docstring: layout, stages, expert)."""

    name = "insertion"
    description = (
        "The right arm picks up the red peg, the left the blue socket, and the peg is inserted into the socket."
    )
    instruction = "Pick up the peg and the socket and insert the peg into the socket."
    max_steps = 400

    def stages(self) -> list[Stage]:
        return [
            Stage("touch_both", touch_both),
            Stage("lift_both", lift_both, "grasp_peg_and_socket"),
            Stage("peg_in_socket", peg_in_socket, "insert_peg"),
            Stage("pin_touched", pin_touched),
        ]

    def subtasks(self) -> list[Subtask]:
        return [
            Subtask(
                "grasp_peg_and_socket",
                "Grasp the peg with the right gripper and the socket with the left, and lift both.",
                lift_both,
                "both",
                6.0,
            ),
            Subtask(
                "insert_peg",
                "Insert the held peg into the held socket until it touches the pin.",
                pin_touched,
                "both",
                8.0,
            ),
        ]

    def add_to_scene(self, spec: Any) -> None:
        scene: rm.Scene = spec
        scene.add_table(TABLE, TABLE_CENTER, TABLE_HALF)
        scene.add_free_box(PEG, rm.aloha_to_base(0.15, 0.5, PEG_HALF[2]), PEG_HALF, PEG_MASS, rgba="0.85 0.1 0.1 1")
        scene.add(_socket_xml(rm.aloha_to_base(-0.15, 0.5, SOCKET_HALF_HEIGHT)))

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        peg, socket = spawn(rng)
        for name, pos in ((PEG, peg), (SOCKET, socket)):
            joint = model.joint(f"{name}_joint")
            adr, dadr = int(joint.qposadr[0]), int(joint.dofadr[0])
            data.qpos[adr : adr + 3] = pos
            data.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
            data.qvel[dadr : dadr + 6] = 0.0

    def sim_extras(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        import mujoco

        dist = mujoco.mj_geomDistance(model, data, model.geom(PEG).id, model.geom(PIN).id, 0.05, None)
        return {PIN_DISTANCE: float(dist)}

    def controllers(self) -> dict[str, SubtaskController]:
        return {"grasp_peg_and_socket": GraspPegAndSocket(), "insert_peg": InsertPeg()}
