"""Wipe Table: grasp a sponge, wipe a marked dirty patch clean, put the sponge back.

The robot is parked in front of a table. A yellow sponge lies on the right arm's side; a brown
patch of ``PATCH_CELLS`` cells is marked on the table ahead. A cell counts as cleaned once the
sponge has been seen touching the table with the cell's centre under its footprint; cleaned
cells turn the table's colour, and ``SimState.extras["cleaned_fraction"]`` tracks the fraction.
Success: at least 90% of the patch cleaned and the sponge released, resting on the table where
it was picked up (within ``HOME_TOL``).

The sponge is a round pad (its grasp and footprint do not depend on its heading) and is wiped in
strokes along the finger axis only. The cleaned cells live in the simulator state (a mocap
body's position), so ``SimRobot.snapshot`` / ``restore`` carry them.

Subtasks (skills), all with the right arm: ``grasp_sponge``, ``wipe_patch``, ``place_sponge``
(the stages have the same names and predicates). Episodes take about 800 control steps (50 seeds:
mean 812, max 834).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import SimState
from hardware.sim import model as rm
from hardware.sim.ik import top_down_quat
from hardware.sim.tasks.base import Stage, Subtask, SubtaskController, Task
from hardware.sim.tasks.expert import (
    CLOSED,
    OPEN,
    ArmJoints,
    ArmLine,
    ArmTo,
    Call,
    Ctx,
    ExpertController,
    Grip,
    Phase,
    Wait,
    holding,
    quat_to_mat,
    smoothstep,
)

if TYPE_CHECKING:
    import mujoco

TABLE = "wipe_table"
SPONGE = "sponge"
PATCH = "dirty_patch"
SPOT = "sponge_spot"
"""A grey disc marking where the sponge lies at the start and must be put back."""
MEMORY = "wipe_memory"
"""A geometry-free mocap body whose position stores the task's memory (cleaned cells as bits, picked
flag), so that the simulator state alone (``mj_resetData``, ``SimRobot.snapshot`` / ``restore``)
carries it."""
SPONGE_RADIUS = 0.03
SPONGE_HALF_HEIGHT = 0.025
"""The sponge is a round pad (a cylinder): its footprint and grasp do not depend on its heading."""
CELL = 0.02
"""Side of one patch cell (m)."""
PATCH_CELLS = (6, 6)
"""Cells along world x and y: the patch is 0.12 m x 0.12 m."""
CLEAN_GOAL = 0.9
HOME_TOL = 0.04
"""How close to its pick-up spot the sponge must be put back (m)."""
ARM = "right"
FINGERS = tuple(f"{ARM}_{f}" for f in ("left_finger_link", "right_finger_link"))
DIRTY_RGBA = (0.33, 0.22, 0.1, 1.0)
CLEAN_RGBA = (0.55, 0.42, 0.3, 1.0)
"""The table's own colour: a cleaned cell disappears."""
TABLE_CENTER = (rm.TABLE_EDGE_X + 0.3, 0.0)
TABLE_HALF = (0.3, 0.5)
REST_Z = rm.TABLE_HEIGHT + SPONGE_HALF_HEIGHT


def cleaned_fraction(state: SimState) -> float:
    return float(state.extras.get("cleaned_fraction", 0.0))


def sponge_held(state: SimState) -> bool:
    """Both right fingers on the sponge."""
    return all(state.touching(f, SPONGE) for f in FINGERS)


def sponge_released(state: SimState) -> bool:
    """No finger of either gripper touches the sponge."""
    return not any(
        state.touching(f"{s}_{f}", SPONGE) for s in rm.SIDES for f in ("left_finger_link", "right_finger_link")
    )


def sponge_grasped(state: SimState) -> bool:
    """Held in the right gripper and lifted at least 3 cm off the table."""
    pose = state.object_poses.get(SPONGE)
    return pose is not None and sponge_held(state) and float(pose[2]) > REST_Z + 0.03


def patch_clean(state: SimState) -> bool:
    return cleaned_fraction(state) >= CLEAN_GOAL


def sponge_home(state: SimState) -> bool:
    """Picked up since the reset, then released resting on the table within ``HOME_TOL`` of its spot."""
    pose = state.object_poses.get(SPONGE)
    home = state.extras.get("sponge_home")
    if pose is None or home is None or not state.extras.get("sponge_picked", False):
        return False
    near = float(np.hypot(pose[0] - home[0], pose[1] - home[1])) < HOME_TOL
    resting = state.touching(SPONGE, TABLE) and abs(float(pose[2]) - REST_Z) < 0.01
    return near and resting and sponge_released(state)


def wiped_and_back(state: SimState) -> bool:
    return patch_clean(state) and sponge_home(state)


def cell_centers(center: np.ndarray) -> np.ndarray:
    """World (x, y) of every patch cell for a patch centred at ``center``, shape (nx, ny, 2)."""
    nx, ny = PATCH_CELLS
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.stack([center[0] + (i - (nx - 1) / 2) * CELL, center[1] + (j - (ny - 1) / 2) * CELL], axis=-1)


def _patch_center(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    return np.array(data.mocap_pos[int(model.body(PATCH).mocapid[0])][:2], dtype=np.float64)


def _read_memory(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, bool]:
    """The cleaned cells and the picked-up flag, kept in the memory mocap body's position."""
    pos = data.mocap_pos[int(model.body(MEMORY).mocapid[0])]
    n = PATCH_CELLS[0] * PATCH_CELLS[1]
    half = (n + 1) // 2
    words = (int(round(float(pos[0]))), int(round(float(pos[1]))))
    bits = [(words[0] >> k) & 1 for k in range(half)] + [(words[1] >> k) & 1 for k in range(n - half)]
    return np.array(bits, dtype=bool).reshape(PATCH_CELLS), bool(round(float(pos[2])))


def _write_memory(model: mujoco.MjModel, data: mujoco.MjData, cleaned: np.ndarray, picked: bool) -> None:
    flat = [bool(b) for b in np.asarray(cleaned).ravel()]
    half = (len(flat) + 1) // 2
    lo = sum(1 << k for k, b in enumerate(flat[:half]) if b)
    hi = sum(1 << k for k, b in enumerate(flat[half:]) if b)
    data.mocap_pos[int(model.body(MEMORY).mocapid[0])] = (float(lo), float(hi), 1.0 if picked else 0.0)


class WipeTable(Task):
    """Grasp the sponge, wipe the dirty patch to 90% clean, put the sponge back (right arm)."""

    name = "wipe_table"
    description = "Grasp a sponge, wipe the marked dirty patch on the table clean, and put the sponge back."
    instruction = "Wipe the dirty patch off the table with the sponge, then put the sponge back."
    max_steps = 1500

    def __init__(self) -> None:
        self._painted: np.ndarray | None = None

    def stages(self) -> list[Stage]:
        return [
            Stage("grasp_sponge", sponge_grasped, "grasp_sponge"),
            Stage("wipe_patch", patch_clean, "wipe_patch"),
            Stage("place_sponge", sponge_home, "place_sponge"),
        ]

    def success(self, state: SimState) -> bool:
        """At least 90% of the patch cleaned and the sponge released back at its spot."""
        return wiped_and_back(state)

    def subtasks(self) -> list[Subtask]:
        return [
            Subtask(
                "grasp_sponge",
                "Pick the sponge up from the table with the right gripper.",
                sponge_grasped,
                "right",
                20.0,
            ),
            Subtask(
                "wipe_patch", "Wipe the dirty patch with the held sponge until it is clean.", patch_clean, "right", 30.0
            ),
            Subtask("place_sponge", "Put the sponge back where it was and let go of it.", sponge_home, "right", 20.0),
        ]

    def add_to_scene(self, spec: Any) -> None:
        spec.add_table(TABLE, TABLE_CENTER, TABLE_HALF)
        spec.add(
            f'<body name="{SPONGE}" pos="0.54 -0.38 {REST_Z:.4g}">'
            f'<freejoint name="{SPONGE}_joint"/>'
            f'<geom name="{SPONGE}" type="cylinder" size="{SPONGE_RADIUS} {SPONGE_HALF_HEIGHT}" mass="0.05" '
            f'rgba="0.95 0.85 0.15 1" friction="2 0.03 0.0001" condim="4" contype="{rm.OBJECT}" '
            f'conaffinity="{rm.STATIC | rm.OBJECT | rm.LINK | rm.PAD}"/></body>'
        )
        # A grippy sponge in the hand (2 with the pads) that slides easily on the table (0.3).
        spec.contacts.append(
            f'<pair geom1="{SPONGE}" geom2="{TABLE}_top" condim="3" friction="0.3 0.3 0.005 0.0001 0.0001"/>'
        )
        nx, ny = PATCH_CELLS
        cells = "".join(
            f'<geom name="{PATCH}_{i}_{j}" type="box" size="{0.48 * CELL:.4g} {0.48 * CELL:.4g} 0.0005" '
            f'pos="{(i - (nx - 1) / 2) * CELL:.4g} {(j - (ny - 1) / 2) * CELL:.4g} 0.0005" '
            f'rgba="{" ".join(str(c) for c in DIRTY_RGBA)}" contype="0" conaffinity="0"/>'
            for i in range(nx)
            for j in range(ny)
        )
        spec.add(f'<body name="{PATCH}" mocap="true" pos="0.59 -0.08 {rm.TABLE_HEIGHT:.4g}">{cells}</body>')
        spec.add(
            f'<body name="{SPOT}" mocap="true" pos="0.54 -0.38 {rm.TABLE_HEIGHT:.4g}">'
            f'<geom type="cylinder" size="{SPONGE_RADIUS + 0.01:.4g} 0.0004" pos="0 0 0.0004" rgba="0.4 0.4 0.45 1" '
            'contype="0" conaffinity="0"/></body>'
        )
        spec.add(f'<body name="{MEMORY}" mocap="true" pos="0 0 0"/>')

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        sx, sy = rng.uniform(0.50, 0.58), rng.uniform(-0.42, -0.34)
        px, py = rng.uniform(0.56, 0.62), rng.uniform(-0.12, -0.04)
        jnt = model.joint(f"{SPONGE}_joint")
        adr, dadr = int(jnt.qposadr[0]), int(jnt.dofadr[0])
        data.qpos[adr : adr + 7] = [sx, sy, REST_Z, 1.0, 0.0, 0.0, 0.0]
        data.qvel[dadr : dadr + 6] = 0.0
        data.mocap_pos[int(model.body(PATCH).mocapid[0])] = [px, py, rm.TABLE_HEIGHT]
        data.mocap_pos[int(model.body(SPOT).mocapid[0])] = [sx, sy, rm.TABLE_HEIGHT]
        _write_memory(model, data, np.zeros(PATCH_CELLS, dtype=bool), False)
        self._painted = None

    def _update_cleaning(self, model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, bool]:
        """Mark the cells under the sponge if it touches the table now; repaint; return (cleaned, picked)."""
        cleaned, picked = _read_memory(model, data)
        sponge_body = int(model.body(SPONGE).id)
        table_body = int(model.body(TABLE).id)
        touching = False
        for k in range(data.ncon):
            c = data.contact[k]
            if {int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])} == {sponge_body, table_body}:
                touching = True
                break
        picked = picked or float(data.xpos[sponge_body][2]) > REST_Z + 0.03
        if touching:
            rel = cell_centers(_patch_center(model, data)) - data.xpos[sponge_body][:2]
            cleaned = cleaned | (np.hypot(rel[..., 0], rel[..., 1]) <= SPONGE_RADIUS)
        _write_memory(model, data, cleaned, picked)
        if self._painted is None or not np.array_equal(self._painted, cleaned):
            nx, ny = PATCH_CELLS
            for i in range(nx):
                for j in range(ny):
                    model.geom(f"{PATCH}_{i}_{j}").rgba = CLEAN_RGBA if cleaned[i, j] else DIRTY_RGBA
            self._painted = cleaned.copy()
        return cleaned, picked

    def sim_extras(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        """Cleaning progress (updated here, at every observation) and the layout the expert reads."""
        cleaned, picked = self._update_cleaning(model, data)
        spot = data.mocap_pos[int(model.body(SPOT).mocapid[0])]
        return {
            "cleaned_fraction": float(cleaned.mean()),
            "cleaned_cells": cleaned,
            "patch_center": _patch_center(model, data),
            "patch_size": np.array(PATCH_CELLS, dtype=np.float64) * CELL,
            "sponge_home": np.array(spot[:2], dtype=np.float64),
            "sponge_picked": picked,
            "table_z": rm.TABLE_HEIGHT,
        }

    def controllers(self) -> dict[str, SubtaskController]:
        return {"grasp_sponge": GraspSponge(), "wipe_patch": WipePatch(), "place_sponge": PlaceSponge()}


def _sponge_pose(ctx: Ctx) -> np.ndarray:
    assert ctx.obs.sim is not None
    return np.asarray(ctx.obs.sim.object_poses[SPONGE], dtype=np.float64)


def _held_offset(ctx: Ctx) -> np.ndarray:
    """The sponge's centre in the pinch point's frame, measured now (how the sponge sits in the hand)."""
    site_p, site_q = ctx.measured_pose(ARM)
    return np.asarray(quat_to_mat(site_q).T @ (_sponge_pose(ctx)[:3] - site_p))


def _site_for_sponge(offset: np.ndarray, xy: tuple[float, float], bottom_z: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the (top-down) pinch point must be for the held sponge to stand at ``xy`` with its bottom at ``bottom_z``."""
    quat = top_down_quat(0.0)
    centre = np.array([xy[0], xy[1], bottom_z + SPONGE_HALF_HEIGHT])
    return centre - quat_to_mat(quat) @ offset, quat


class PressLine(ArmLine):
    """A wiping stroke that keeps the sponge on the table: it sinks the hand while no contact is seen.

    The arm's position servos lag a moving target by a few millimetres, more than the commanded
    press, so the stroke reads the contact from each observation and lowers its target (up to
    ``max_sink``) until the sponge touches, relaxing slowly while it does.
    """

    sink_rate = 0.0006
    relax_rate = 0.0001
    max_sink = 0.02

    def __init__(self, side: str, target: Any, speed: float, shared: dict[str, float]) -> None:
        super().__init__(side, target, speed)
        self.shared = shared

    def correction(self, ctx: Ctx) -> np.ndarray:
        assert ctx.obs.sim is not None
        sink = self.shared.get("sink", 0.0)
        if ctx.obs.sim.touching(SPONGE, TABLE):
            sink = max(0.0, sink - self.relax_rate)
        else:
            sink = min(self.max_sink, sink + self.sink_rate)
        self.shared["sink"] = sink
        return np.array([0.0, 0.0, -sink])


def _pick_up(ctx: Ctx) -> list[Phase]:
    """Phases that take the sponge into the right hand and lift it, or nothing if it is held already."""
    if holding(ctx.obs, ARM) == SPONGE:
        return []

    def over(dz: float) -> Any:
        def target(c: Ctx) -> tuple[np.ndarray, np.ndarray]:
            pose = _sponge_pose(c)
            top = float(pose[2]) + SPONGE_HALF_HEIGHT
            return np.array([pose[0], pose[1], top + dz]), top_down_quat(0.0)

        return target

    return [
        Grip({ARM: OPEN}, ramp=3, hold=2, profile=smoothstep),
        ArmTo(ARM, over(0.10), speed=0.3),
        ArmLine(ARM, over(-0.014), speed=0.12),
        Grip({ARM: CLOSED}, ramp=15, hold=10, profile=smoothstep),
        ArmLine(ARM, over(0.08), speed=0.15),
    ]


def _measure_grip(memo: dict[str, np.ndarray]) -> Phase:
    """A phase recording how the sponge sits in the hand, for the targets planned after it."""

    def measure(c: Ctx) -> None:
        memo["offset"] = _held_offset(c)

    return Call(measure)


class GraspSponge(ExpertController):
    """Open, come down over the sponge, pinch its upper part, lift (just lift if it is already held)."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        phases = _pick_up(ctx)
        if not phases:
            phases = [ArmLine(ARM, lambda c: (c.commanded_pose(ARM)[0] + np.array([0.0, 0.0, 0.06]), None), speed=0.1)]
        return phases


class WipePatch(ExpertController):
    """Press the held sponge on the table and sweep it over the patch in overlapping rows.

    Started without the sponge in hand, it picks the sponge up first.
    """

    press = 0.004
    """How far below the table surface the sponge's bottom is commanded while wiping (m)."""
    speed = 0.07
    """Stroke speed (m/s)."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        ex = ctx.obs.sim.extras
        center = np.asarray(ex["patch_center"], dtype=np.float64)
        size = np.asarray(ex["patch_size"], dtype=np.float64)
        table_z = float(ex["table_z"])
        memo: dict[str, np.ndarray] = {}
        swath = 2 * SPONGE_RADIUS - 0.015
        rows = max(1, int(np.ceil(size[0] / swath)))
        if rows == 1:
            xs = [float(center[0])]
        else:
            xs = list(
                np.linspace(
                    center[0] - size[0] / 2 + swath / 2 - 0.005, center[0] + size[0] / 2 - swath / 2 + 0.005, rows
                )
            )
        ys = (float(center[1] - size[1] / 2 - 0.02), float(center[1] + size[1] / 2 + 0.02))
        low = table_z - self.press

        def at(x: float, y: float, z: float) -> Any:
            return lambda c: _site_for_sponge(memo["offset"], (x, y), z)

        shared: dict[str, float] = {}
        phases: list[Phase] = [
            *_pick_up(ctx),
            _measure_grip(memo),
            ArmTo(ARM, at(xs[0], ys[0], table_z + 0.05), speed=0.3),
            ArmLine(ARM, at(xs[0], ys[0], low), speed=0.08),
        ]
        for r, x in enumerate(xs):
            start, end = ys[r % 2], ys[1 - r % 2]
            if r > 0:
                # Strokes run along the finger axis only: dragging the sponge across it would twist it
                # about the pinch axis, so the sponge is lifted to change rows.
                phases.append(ArmLine(ARM, at(xs[r - 1], start, table_z + 0.01), speed=0.1))
                phases.append(ArmLine(ARM, at(x, start, table_z + 0.01), speed=0.1))
                phases.append(ArmLine(ARM, at(x, start, low), speed=0.08))
                phases.append(Call(lambda c: shared.update(sink=0.0)))
            phases.append(PressLine(ARM, at(x, end, low), self.speed, shared))
        phases.append(ArmLine(ARM, lambda c: (c.commanded_pose(ARM)[0] + np.array([0.0, 0.0, 0.06]), None), speed=0.1))
        return phases


class PlaceSponge(ExpertController):
    """Lift, carry the sponge over its spot, set it down, let go, retreat (picking it up first if needed)."""

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        ex = ctx.obs.sim.extras
        home = np.asarray(ex["sponge_home"], dtype=np.float64)
        table_z = float(ex["table_z"])
        memo: dict[str, np.ndarray] = {}

        def at(z: float) -> Any:
            return lambda c: _site_for_sponge(memo["offset"], (home[0], home[1]), z)

        pick = _pick_up(ctx)
        if not pick:
            pick = [ArmLine(ARM, lambda c: (c.commanded_pose(ARM)[0] + np.array([0.0, 0.0, 0.04]), None), speed=0.1)]
        return [
            *pick,
            _measure_grip(memo),
            ArmTo(ARM, at(table_z + 0.06), speed=0.3),
            ArmLine(ARM, at(table_z + 0.003), speed=0.1),
            Grip({ARM: OPEN}, ramp=9, hold=6, profile=smoothstep),
            ArmLine(ARM, lambda c: (c.commanded_pose(ARM)[0] + np.array([0.0, 0.0, 0.08]), None), speed=0.2),
            ArmJoints(ARM),
            Wait(5),
        ]
