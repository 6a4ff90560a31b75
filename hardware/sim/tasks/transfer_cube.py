"""Transfer Cube (ALOHA): the right arm picks up a red cube and hands it to the left arm.

Layout. ALOHA's static table layout mapped onto the parked mobile robot by
``hardware.sim.model.aloha_to_base`` (ALOHA's depth y -> forward, ALOHA's x -> rightward): the
robot stands at the world origin facing +x, the table surface is at the arm mounts' height
(``TABLE_HEIGHT``), and the cube (half-size 0.02 m, 0.05 kg, axis-aligned) spawns uniformly at
ALOHA x in [0, 0.2], y in [0.4, 0.6], i.e. base-frame x in [0.50, 0.70], y in [-0.20, 0.00]:
on the right arm's side of the centre line.

Stages (predicates on ``SimState`` contacts and poses; ALOHA's four reward stages):

1. ``right_touch``: a right finger touches the cube.
2. ``right_lift``: a right finger touches it and it is off the table (no table contact, its
   bottom at least 5 mm above the surface, so a cube on the floor never counts).
3. ``left_touch``: a left finger touches the cube.
4. ``handover``: a left finger touches it, it is off the table, and the right fingers have let
   go. ALOHA's last stage does not ask for the release; ours does, because the subtask is a
   handover.

Subtasks: ``grasp_cube`` (right arm grasps and lifts; done = stage 2) and ``handover_cube``
(left takes it, right lets go; done = success = stage 4). The expert grasps top-down with the
right fingers closing along the robot's forward axis, carries the cube to a meeting point above
the table's centre line, and the left gripper comes in sideways with its fingers closing
vertically (on the cube's top and bottom faces), so neither gripper is in the other's way.
An episode takes about 290 control steps to success and about 410 with the release and retreat played
out, as demonstrations record it (ALOHA: 400).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import FloatArray, SimState
from hardware.sim import model as rm
from hardware.sim.ik import quat_from_axes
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
    Wait,
    box_finger_axis,
    down_quat,
)

if TYPE_CHECKING:
    import mujoco

CUBE = "cube"
CUBE_HALF = 0.02
CUBE_MASS = 0.05
TABLE = "table"
TABLE_CENTER = (rm.TABLE_EDGE_X + 0.3, 0.0)
TABLE_HALF = (0.3, 0.55)
SPAWN_ALOHA_X = (0.0, 0.2)
SPAWN_ALOHA_Y = (0.4, 0.6)
LIFT_CLEARANCE = 0.005
"""How far the cube's bottom must be above the table surface to count as lifted (m)."""
MEET = np.array([0.57, 0.0, rm.TABLE_HEIGHT + 0.16])
"""Where the cube is handed over, base frame (m): above the table's centre line."""

LEFT_APERTURE = 0.75
"""How far the left gripper opens for the take-over: its upper finger then passes between the
cube's top and the right gripper's body (the two arms do not collide in the model, so the
expert keeps them apart itself)."""

RIGHT_FINGERS = ("right_left_finger_link", "right_right_finger_link")
LEFT_FINGERS = ("left_left_finger_link", "left_right_finger_link")


def touching_any(state: SimState, bodies: tuple[str, ...], obj: str) -> bool:
    """True when any of ``bodies`` touches ``obj``."""
    return any(state.touching(b, obj) for b in bodies)


def off_table(state: SimState, obj: str, half_height: float) -> bool:
    """The object touches no table and its bottom is clearly above the table surface."""
    z = float(state.object_poses[obj][2])
    return not state.touching(obj, TABLE) and z - half_height > rm.TABLE_HEIGHT + LIFT_CLEARANCE


def right_touch(state: SimState) -> bool:
    return touching_any(state, RIGHT_FINGERS, CUBE)


def right_lift(state: SimState) -> bool:
    return right_touch(state) and off_table(state, CUBE, CUBE_HALF)


def left_touch(state: SimState) -> bool:
    return touching_any(state, LEFT_FINGERS, CUBE)


def handover(state: SimState) -> bool:
    return left_touch(state) and off_table(state, CUBE, CUBE_HALF) and not right_touch(state)


def cube_spawn(rng: np.random.Generator) -> FloatArray:
    """A seeded cube position (world = base frame at reset), from ALOHA's spawn box."""
    x = rng.uniform(*SPAWN_ALOHA_X)
    y = rng.uniform(*SPAWN_ALOHA_Y)
    return rm.aloha_to_base(x, y, CUBE_HALF)


# -- the expert ------------------------------------------------------------------------------


def right_pinch(ctx: Ctx) -> FloatArray:
    """Right gripper pointing down, fingers closing across the cube's two faces nearest the robot's forward axis."""
    forward = rm.base_to_world(ctx.base_pose, (1.0, 0.0, 0.0)) - rm.base_to_world(ctx.base_pose, (0.0, 0.0, 0.0))
    return down_quat(box_finger_axis(ctx.object(CUBE)[3:7], prefer=forward))


LEFT_SIDEWAYS = quat_from_axes((0.0, -1.0, 0.0), (0.0, 0.0, 1.0))
"""Left gripper pointing to the robot's right (towards the cube), fingers closing vertically."""


def _cube_pos(ctx: Ctx) -> FloatArray:
    return ctx.object(CUBE)[:3]


def _base_point(ctx: Ctx, p: FloatArray) -> FloatArray:
    """A point given in the base frame, in world coordinates at the current base pose."""
    return rm.base_to_world(ctx.base_pose, p)


HOVER = 0.08
"""Pre-grasp height of the right pinch point above the cube's centre (m)."""
LIFT = 0.15
"""How far the grasped cube is lifted (m). The lift must end well above HOVER: a learned policy
sees "above the cube, open" and "lifted, closed" alike when the two heights are close, and
drifts between them (measured: with a 9 cm hover and an 8 cm lift, BC hovered and closed in the
air)."""


class GraspCube(ExpertController):
    """Right arm: above the cube, down slowly, close, lift."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        def above(c: Ctx) -> tuple[FloatArray, FloatArray]:
            return _cube_pos(c) + np.array([0.0, 0.0, HOVER]), right_pinch(c)

        def pinch(c: Ctx) -> tuple[FloatArray, FloatArray]:
            p = _cube_pos(c)
            return np.array([p[0], p[1], rm.TABLE_HEIGHT + 0.027]), right_pinch(c)

        def lift(c: Ctx) -> tuple[FloatArray, FloatArray]:
            p, q = c.commanded_pose("right")
            return p + np.array([0.0, 0.0, LIFT]), q

        return [
            Move({"right": above}, grips={"right": OPEN}, speed=0.35),
            Line({"right": pinch}, speed=0.12),
            Grip({"right": CLOSED}, ramp=12, hold=8),
            Line({"right": lift}, speed=0.1),
            Wait(20),
        ]


class HandoverCube(ExpertController):
    """Both arms: the right brings the cube to the meeting point, the left takes it, the right lets go."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        if not right_touch(ctx.obs.sim):
            return [Wait(25)]  # Nothing to hand over: the right gripper does not hold the cube.

        def meet_right(c: Ctx) -> tuple[FloatArray, FloatArray]:
            # Keep the cube's offset in the grip: put the cube (not the pinch point) at MEET.
            grip, q = c.commanded_pose("right")
            offset = grip - _cube_pos(c)
            return _base_point(c, MEET) + offset, q

        def left_ready(c: Ctx) -> tuple[FloatArray, FloatArray]:
            return _base_point(c, MEET) + np.array([0.0, 0.07, 0.0]), LEFT_SIDEWAYS

        def left_take(c: Ctx) -> tuple[FloatArray, FloatArray]:
            return _cube_pos(c) + np.array([0.0, 0.004, 0.0]), LEFT_SIDEWAYS

        def right_away(c: Ctx) -> tuple[FloatArray, FloatArray]:
            p, q = c.commanded_pose("right")
            return p + np.array([0.0, -0.03, 0.07]), q

        def left_back(c: Ctx) -> tuple[FloatArray, FloatArray]:
            p, q = c.commanded_pose("left")
            return p + np.array([0.0, 0.04, 0.0]), q

        return [
            # No pause at the ready pose and a brisk last approach: a learned policy that sees
            # "standing still" or "creeping at 1 mm per step" in its demonstrations learns to stall
            # there (measured: BC stopped 1.2 cm short of the cube and never closed).
            Move({"right": meet_right, "left": left_ready}, grips={"left": LEFT_APERTURE}, speed=0.25),
            Line({"left": left_take}, speed=0.1),
            Grip({"left": CLOSED}, ramp=12, hold=10),
            Grip({"right": OPEN}, ramp=10, hold=10),
            Line({"right": right_away, "left": left_back}, speed=0.08),
            Wait(20),
        ]


class TransferCube(Task):
    """ALOHA's Transfer Cube on the mobile RoboMatch (module docstring: layout, stages, expert)."""

    name = "transfer_cube"
    description = "The right arm picks up the red cube and hands it over to the left arm."
    instruction = "Pick up the red cube with the right arm and hand it over to the left arm."
    max_steps = 500  # a demonstration plays the hand-over out (release, retreat): about 410 steps

    def stages(self) -> list[Stage]:
        return [
            Stage("right_touch", right_touch),
            Stage("right_lift", right_lift, "grasp_cube"),
            Stage("left_touch", left_touch),
            Stage("handover", handover, "handover_cube"),
        ]

    def subtasks(self) -> list[Subtask]:
        return [
            Subtask(
                "grasp_cube",
                "Grasp the red cube on the table with the right gripper and lift it.",
                right_lift,
                "right",
                6.0,
            ),
            Subtask(
                "handover_cube",
                "Hand the cube held by the right gripper over to the left gripper; the right lets go.",
                handover,
                "both",
                8.0,
            ),
        ]

    def add_to_scene(self, spec: Any) -> None:
        scene: rm.Scene = spec
        scene.add_table(TABLE, TABLE_CENTER, TABLE_HALF)
        scene.add_free_box(
            CUBE, rm.aloha_to_base(0.1, 0.5, CUBE_HALF), (CUBE_HALF,) * 3, CUBE_MASS, rgba="0.85 0.1 0.1 1"
        )

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        adr = int(model.joint(f"{CUBE}_joint").qposadr[0])
        data.qpos[adr : adr + 3] = cube_spawn(rng)
        data.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
        dadr = int(model.joint(f"{CUBE}_joint").dofadr[0])
        data.qvel[dadr : dadr + 6] = 0.0

    def controllers(self) -> dict[str, SubtaskController]:
        return {"grasp_cube": GraspCube(), "handover_cube": HandoverCube()}
