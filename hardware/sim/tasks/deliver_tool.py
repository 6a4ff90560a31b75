"""Deliver Tool (RoboMatch paper, Table III): fetch a screw and a pouch from a tool table, put both
into a tray on a workbench, and come back.

Layout. The robot starts at the world origin facing +x. A tool table stands 1.3-1.7 m away ahead
on the left (bearing 35-75 deg), a workbench as far ahead on the right (bearing -35 to -75 deg);
each table is turned to face the robot's approach, with a parking pose in front of it
(``extras["tool_park"]``, ``extras["bench_park"]``: where the base must stop for the arms to
reach it). On the tool table lie a screw (right of the parking pose's centre line) and a tool
pouch (left of it), each at a seeded spot and heading; on the workbench stands an open tray.

The paper's six stages, one subtask (skill) each; the two grasps use different arms:

- ``move_to_tool_table`` / Move: the base is parked at the tool table (5 cm, 0.1 rad).
- ``grasp_screw`` / Grasp (screw): the right fingers hold the screw 5 cm above the tool table.
- ``grasp_pouch`` / Grasp (pouch): the left fingers hold the pouch 5 cm above the tool table.
- ``move_to_workbench`` / Move (workbench): parked at the workbench, both tools still held.
- ``put_tools`` / Put: screw and pouch lie in the tray, released.
- ``return_to_start`` / Back: Put holds and the base is within 10 cm and 0.2 rad of its start.

Episodes take about 1650-2050 control steps (50 seeds: mean 1826, max 2040).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import FloatArray, SimState
from hardware.sim import model as rm
from hardware.sim.ik import top_down_quat
from hardware.sim.motion import wrap
from hardware.sim.tasks.base import Stage, Subtask, SubtaskController, Task
from hardware.sim.tasks.expert import (
    CLOSED,
    OPEN,
    ArmJoints,
    ArmLine,
    ArmTo,
    Ctx,
    Drive,
    ExpertController,
    Grip,
    Phase,
    Together,
    Wait,
    holding,
    quat_yaw,
    smoothstep,
)

if TYPE_CHECKING:
    import mujoco

SCREW = "screw"
POUCH = "pouch"
TOOL_TABLE = "tool_table"
WORKBENCH = "workbench"
TRAY = "tray"
SCREW_HALF = (0.05, 0.015, 0.015)
"""A large screw (or screwdriver) as a bar: long axis, across the fingers, height (m)."""
POUCH_HALF = (0.045, 0.024, 0.03)
"""A small tool pouch (m)."""
TABLE_HALF = (0.3, 0.45)
"""Half depth (away from the parked robot) and half width of both tables (m)."""
TRAY_INNER_HALF = (0.09, 0.17)
"""Tray inside, half depth and half width (m)."""
TRAY_WALL = (0.005, 0.03)
TRAY_X = 0.56
"""Tray centre ahead of the workbench's parking pose (m)."""
PARK_TOL = (0.05, 0.1)
BACK_TOL = (0.10, 0.2)
START_POSE = (0.0, 0.0, 0.0)
CARRY = {"left": (0.42, 0.22, 1.02), "right": (0.42, -0.22, 1.02)}
"""Where each grip site carries its tool while the base drives, base frame (m)."""
TOOL_ARM = {SCREW: "right", POUCH: "left"}
TOOLS = {arm: tool for tool, arm in TOOL_ARM.items()}


def _fingers(side: str) -> tuple[str, str]:
    return (f"{side}_left_finger_link", f"{side}_right_finger_link")


def _held(state: SimState, obj: str) -> bool:
    return all(state.touching(f, obj) for f in _fingers(TOOL_ARM[obj]))


def _released(state: SimState, obj: str) -> bool:
    return not any(state.touching(f, obj) for s in rm.SIDES for f in _fingers(s))


def _lifted(state: SimState, obj: str, half_height: float) -> bool:
    p = state.object_poses.get(obj)
    return p is not None and float(p[2]) > rm.TABLE_HEIGHT + half_height + 0.05


def _near(pose: FloatArray, goal: FloatArray, tol: tuple[float, float]) -> bool:
    return (
        math.hypot(float(pose[0] - goal[0]), float(pose[1] - goal[1])) < tol[0]
        and abs(wrap(float(pose[2] - goal[2]))) < tol[1]
    )


def at_tool_table(state: SimState) -> bool:
    """The base is parked in front of the tool table."""
    return _near(np.asarray(state.extras["base_pose"]), np.asarray(state.extras["tool_park"]), PARK_TOL)


def screw_grasped(state: SimState) -> bool:
    return _held(state, SCREW) and _lifted(state, SCREW, SCREW_HALF[2])


def pouch_grasped(state: SimState) -> bool:
    return _held(state, POUCH) and _lifted(state, POUCH, POUCH_HALF[2])


def at_workbench(state: SimState) -> bool:
    """Parked in front of the workbench with both tools in hand."""
    parked = _near(np.asarray(state.extras["base_pose"]), np.asarray(state.extras["bench_park"]), PARK_TOL)
    return parked and _held(state, SCREW) and _held(state, POUCH)


def in_tray(state: SimState, obj: str) -> bool:
    """``obj`` lies inside the tray (within its walls, below the rim) and no finger touches it."""
    p = state.object_poses.get(obj)
    tray = state.extras.get("tray_pose")
    if p is None or tray is None:
        return False
    c, s = math.cos(float(tray[2])), math.sin(float(tray[2]))
    dx, dy = float(p[0] - tray[0]), float(p[1] - tray[1])
    u, v = c * dx + s * dy, -s * dx + c * dy
    inside = abs(u) < TRAY_INNER_HALF[0] and abs(v) < TRAY_INNER_HALF[1]
    low = float(p[2]) < rm.TABLE_HEIGHT + TRAY_WALL[1] + 0.04
    return inside and low and _released(state, obj)


def tools_put(state: SimState) -> bool:
    return in_tray(state, SCREW) and in_tray(state, POUCH)


def base_home(state: SimState) -> bool:
    return _near(np.asarray(state.extras["base_pose"]), np.asarray(state.extras["start_pose"]), BACK_TOL)


def back_done(state: SimState) -> bool:
    return tools_put(state) and base_home(state)


def _table_xml(name: str, center: tuple[float, float], yaw: float, half: tuple[float, float]) -> str:
    """A static table turned by ``yaw``: a top slab at the arms' height on four legs."""
    top = 0.02
    leg = (rm.TABLE_HEIGHT - 2 * top) / 2
    col = f'contype="{rm.STATIC}" conaffinity="{rm.OBJECT | rm.LINK | rm.PAD}"'
    legs = "".join(
        f'<geom type="box" size="0.025 0.025 {leg:.4g}" pos="{sx * (half[0] - 0.04):.4g} {sy * (half[1] - 0.04):.4g} '
        f'{leg:.4g}" rgba="0.3 0.3 0.3 1" {col}/>'
        for sx in (-1, 1)
        for sy in (-1, 1)
    )
    return (
        f'<body name="{name}" pos="{center[0]:.6g} {center[1]:.6g} 0" euler="0 0 {yaw:.6g}">'
        f'<geom name="{name}_top" type="box" size="{half[0]:.6g} {half[1]:.6g} {top}" '
        f'pos="0 0 {rm.TABLE_HEIGHT - top:.6g}" rgba="0.5 0.38 0.27 1" {col} friction="1 0.005 0.0001"/>'
        f"{legs}</body>"
    )


def _tray_xml() -> str:
    t, h = TRAY_WALL
    ix, iy = TRAY_INNER_HALF
    col = f'contype="{rm.STATIC}" conaffinity="{rm.OBJECT | rm.LINK | rm.PAD}" rgba="0.85 0.55 0.1 1"'
    walls = "".join(
        f'<geom type="box" size="{sx:.4g} {sy:.4g} {h / 2:.4g}" pos="{px:.4g} {py:.4g} {h / 2:.4g}" {col}/>'
        for sx, sy, px, py in (
            (ix + 2 * t, t, 0.0, iy + t),
            (ix + 2 * t, t, 0.0, -iy - t),
            (t, iy, ix + t, 0.0),
            (t, iy, -ix - t, 0.0),
        )
    )
    floor = (
        f'<geom type="box" size="{ix:.4g} {iy:.4g} 0.001" pos="0 0 0.001" rgba="0.7 0.45 0.1 1" '
        'contype="0" conaffinity="0"/>'
    )
    return f'<body name="{TRAY}" mocap="true" pos="3 -1 {rm.TABLE_HEIGHT:.4g}">{floor}{walls}</body>'


def park_pose_for(center: FloatArray, yaw: float) -> FloatArray:
    """The base pose in front of a table centred at ``center`` facing ``yaw`` (its near edge at TABLE_EDGE_X)."""
    d = rm.TABLE_EDGE_X + TABLE_HALF[0]
    return np.array([center[0] - d * math.cos(yaw), center[1] - d * math.sin(yaw), yaw])


class DeliverTool(Task):
    """Move, Grasp (screw), Grasp (pouch), Move, Put, Back."""

    name = "deliver_tool"
    description = (
        "Drive to the tool table, grasp the screw with the right arm and the pouch with the left, drive to the "
        "workbench, put both into the tray, and drive back."
    )
    instruction = "Bring the screw and the tool pouch from the tool table to the tray on the workbench, then come back."
    max_steps = 2500

    def __init__(self) -> None:
        self.tool_park = np.array([1.0, 1.0, 0.8])
        self.bench_park = np.array([1.0, -1.0, -0.8])

    def stages(self) -> list[Stage]:
        return [
            Stage("Move", at_tool_table, "move_to_tool_table"),
            Stage("Grasp (screw)", screw_grasped, "grasp_screw"),
            Stage("Grasp (pouch)", pouch_grasped, "grasp_pouch"),
            Stage("Move (workbench)", at_workbench, "move_to_workbench"),
            Stage("Put", tools_put, "put_tools"),
            Stage("Back", back_done, "return_to_start"),
        ]

    def subtasks(self) -> list[Subtask]:
        return [
            Subtask(
                "move_to_tool_table",
                "Drive the base to the tool table and park in front of it.",
                at_tool_table,
                "all",
                20.0,
            ),
            Subtask(
                "grasp_screw",
                "Grasp the screw on the tool table with the right gripper and lift it.",
                screw_grasped,
                "right",
                12.0,
            ),
            Subtask(
                "grasp_pouch",
                "Grasp the tool pouch on the tool table with the left gripper and lift it.",
                pouch_grasped,
                "left",
                12.0,
            ),
            Subtask(
                "move_to_workbench",
                "Carry both tools to the workbench and park in front of it.",
                at_workbench,
                "all",
                25.0,
            ),
            Subtask(
                "put_tools", "Put the screw and the pouch into the tray on the workbench.", tools_put, "both", 12.0
            ),
            Subtask("return_to_start", "Drive the base back to where it started.", base_home, "all", 25.0),
        ]

    def success(self, state: SimState) -> bool:
        """Both tools in the tray and the robot back at its start pose."""
        return back_done(state)

    def add_to_scene(self, spec: Any) -> None:
        spec.add(_table_xml(TOOL_TABLE, (2.0, 2.0), 0.0, TABLE_HALF))
        spec.add(_table_xml(WORKBENCH, (2.0, -2.0), 0.0, TABLE_HALF))
        spec.add(_tray_xml())
        spec.add_free_box(
            SCREW, (2.0, 2.1, 0.8), SCREW_HALF, mass=0.06, rgba="0.6 0.6 0.65 1", friction="1.5 0.01 0.0001"
        )
        spec.add_free_box(
            POUCH, (2.0, 1.9, 0.8), POUCH_HALF, mass=0.08, rgba="0.15 0.25 0.6 1", friction="1.5 0.01 0.0001"
        )

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        parks = []
        for name, sign in ((TOOL_TABLE, 1.0), (WORKBENCH, -1.0)):
            dist = float(rng.uniform(1.3, 1.7))
            bearing = sign * math.radians(float(rng.uniform(35.0, 75.0)))
            yaw = bearing + float(rng.uniform(-0.3, 0.3))
            park = np.array([dist * math.cos(bearing), dist * math.sin(bearing), yaw])
            d = rm.TABLE_EDGE_X + TABLE_HALF[0]
            center = (park[0] + d * math.cos(yaw), park[1] + d * math.sin(yaw))
            body = model.body(name)
            model.body_pos[body.id] = (center[0], center[1], 0.0)
            model.body_quat[body.id] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            parks.append(park)
        self.tool_park, self.bench_park = parks

        def world(park: FloatArray, x: float, y: float) -> tuple[float, float]:
            c, s = math.cos(float(park[2])), math.sin(float(park[2]))
            return float(park[0] + c * x - s * y), float(park[1] + s * x + c * y)

        for obj, half, ys in ((SCREW, SCREW_HALF, (-0.22, -0.12)), (POUCH, POUCH_HALF, (0.12, 0.22))):
            x, y = world(self.tool_park, float(rng.uniform(0.52, 0.60)), float(rng.uniform(*ys)))
            yaw = float(self.tool_park[2]) + float(rng.uniform(-0.5, 0.5))
            jnt = model.joint(f"{obj}_joint")
            adr, dadr = int(jnt.qposadr[0]), int(jnt.dofadr[0])
            data.qpos[adr : adr + 7] = [x, y, rm.TABLE_HEIGHT + half[2], math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
            data.qvel[dadr : dadr + 6] = 0.0
        tx, ty = world(self.bench_park, TRAY_X, 0.0)
        tyaw = float(self.bench_park[2])
        mocap = int(model.body(TRAY).mocapid[0])
        data.mocap_pos[mocap] = (tx, ty, rm.TABLE_HEIGHT)
        data.mocap_quat[mocap] = (math.cos(tyaw / 2), 0.0, 0.0, math.sin(tyaw / 2))

    def sim_extras(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        mocap = int(model.body(TRAY).mocapid[0])
        tray = data.mocap_pos[mocap]
        return {
            "tool_park": self.tool_park.copy(),
            "bench_park": self.bench_park.copy(),
            "tray_pose": np.array([tray[0], tray[1], float(self.bench_park[2])]),
            "start_pose": np.array(START_POSE),
            "table_height": rm.TABLE_HEIGHT,
        }

    def controllers(self) -> dict[str, SubtaskController]:
        return {
            "move_to_tool_table": MoveTo("tool_park"),
            "grasp_screw": GraspTool(SCREW, SCREW_HALF),
            "grasp_pouch": GraspTool(POUCH, POUCH_HALF),
            "move_to_workbench": MoveTo("bench_park"),
            "put_tools": PutTools(),
            "return_to_start": ReturnToStart(),
        }


def _base_point(ctx: Ctx, p: tuple[float, float, float]) -> FloatArray:
    """A base-frame point -> world, at the observed base pose."""
    return rm.base_to_world(ctx.obs.base_pose, p)


def _carry_target(side: str) -> Any:
    def target(c: Ctx) -> tuple[FloatArray, FloatArray]:
        return _base_point(c, CARRY[side]), top_down_quat(float(c.obs.base_pose[2]))

    return target


class MoveTo(ExpertController):
    """Drive the base to a parking pose from ``extras``; arms holding a tool go to their carry pose first."""

    def __init__(self, park_key: str) -> None:
        self.park_key = park_key
        super().__init__()

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        goal = np.asarray(ctx.obs.sim.extras[self.park_key], dtype=np.float64)
        arms: list[Phase] = []
        for side in rm.SIDES:
            if holding(ctx.obs, side):
                arms.append(ArmTo(side, _carry_target(side), speed=0.3))
            else:
                arms.append(ArmJoints(side))
        # Turn gently while carrying: a fast spin swings the held tools out of the fingers.
        carrying = any(holding(ctx.obs, side) for side in rm.SIDES)
        max_w, accel_w = (0.5, 0.6) if carrying else (1.0, 1.5)
        drive = Drive(lambda c: goal, pos_tol=0.01, yaw_tol=0.01, max_w=max_w, accel_w=accel_w)
        return [Together(*arms), drive, Wait(5)]


class GraspTool(ExpertController):
    """Grasp one tool from the top with its arm (right: screw, left: pouch), lift it to the carry pose."""

    def __init__(self, obj: str, half: tuple[float, float, float]) -> None:
        self.obj, self.half = obj, half
        super().__init__()

    def plan(self, ctx: Ctx) -> list[Phase]:
        side = TOOL_ARM[self.obj]
        obj = self.obj

        def over(dz: float) -> Any:
            def target(c: Ctx) -> tuple[FloatArray, FloatArray]:
                assert c.obs.sim is not None
                p = c.obs.sim.object_poses[obj]
                base_yaw = float(c.obs.base_pose[2])
                # Pinch across the tool's short side, of the two headings the one nearest the base's.
                rel = wrap(quat_yaw(p[3:]) - base_yaw)
                rel = (rel + math.pi / 2) % math.pi - math.pi / 2
                return np.array([p[0], p[1], float(p[2]) + dz]), top_down_quat(base_yaw + rel)

            return target

        top = self.half[2]
        # Pinch the upper part, but keep the pads (+-2 cm about the pinch point) off the table.
        grasp_dz = max(top - 0.014, 0.024 - top)
        pick: list[Phase] = []
        if holding(ctx.obs, side) != obj:
            pick = [
                Grip({side: OPEN}, ramp=3, hold=2, profile=smoothstep),
                ArmTo(side, over(top + 0.10), speed=0.35),
                ArmLine(side, over(grasp_dz), speed=0.12),
                Grip({side: CLOSED}, ramp=12, hold=8, profile=smoothstep),
            ]
        return [
            *pick,
            ArmLine(side, over(top + 0.10), speed=0.15),
            ArmTo(side, _carry_target(side), speed=0.3),
        ]


class PutTools(ExpertController):
    """Both arms at once: over the tray's left and right halves, down, open, up, then the start pose."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        tray = np.asarray(ctx.obs.sim.extras["tray_pose"], dtype=np.float64)
        table_z = float(ctx.obs.sim.extras["table_height"])
        c, s = math.cos(float(tray[2])), math.sin(float(tray[2]))

        def spot(side: str, height: float) -> Any:
            v = 0.08 if side == "left" else -0.08
            point = np.array([tray[0] - s * v, tray[1] + c * v, table_z + height])
            return lambda ctx_: (point, top_down_quat(float(tray[2])))

        # Only an arm holding its tool puts it down; an empty one keeps out of the way.
        sides = [side for side in rm.SIDES if holding(ctx.obs, side) == TOOLS[side]]
        return [
            Together(*(ArmTo(side, spot(side, 0.16), speed=0.3) for side in sides)),
            Together(*(ArmLine(side, spot(side, 0.085), speed=0.12) for side in sides)),
            Together(*(Grip({side: OPEN}, ramp=9, hold=6, profile=smoothstep) for side in sides)),
            Together(*(ArmLine(side, spot(side, 0.18), speed=0.2) for side in sides)),
            Together(*(ArmJoints(side) for side in rm.SIDES)),
            Wait(5),
        ]


class ReturnToStart(ExpertController):
    """Arms to the start pose (grippers open), then drive the base back to the start pose from ``extras``."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        start = np.asarray(ctx.obs.sim.extras["start_pose"], dtype=np.float64)
        return [
            Together(
                *(ArmJoints(side) for side in rm.SIDES),
                Grip(dict.fromkeys(rm.SIDES, OPEN), ramp=6, hold=4, profile=smoothstep),
            ),
            Drive(lambda c: start, pos_tol=0.02, yaw_tol=0.03, allow_reverse=True),
        ]
