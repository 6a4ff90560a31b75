"""Sort Workpiece: coloured workpieces on a table, each to be put into the bin of its colour.

The robot is parked in front of a table with a row of bins (one per colour in play, two or three
colours) across its middle and the workpieces (small cubes) scattered in front of it. The seed
picks how many pieces there are (``MIN_PIECES`` to ``MAX_PIECES``), how many colours, their
colours, which bin slot holds which colour, and where every piece lies. Pieces not in play are
parked on the floor away from the robot. Each piece lies on the side of the arm that can reach
both it and its bin, and that arm moves it.

Subtasks (skills): ``sort_piece_1`` ... ``sort_piece_N``, one per piece in play and in order:
``sort_piece_k`` puts piece k into the bin of its colour. Before the first reset the task lists
``MAX_PIECES`` subtasks (every skill it can ask for). Stages: ``sorted_k``, pieces 1 .. k all in
their bins. Success: every piece in play lies in its bin, released. The expert hands over to the
next piece once its arm is back at the start pose; episodes take about 800-1500 control steps
(three to five pieces; 50 seeds: mean 1098, max 1512).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from hardware.interface import SimState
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

TABLE = "sort_table"
MIN_PIECES = 3
MAX_PIECES = 5
PIECE_HALF = 0.02
"""Workpieces are cubes of 4 cm."""
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.12, 0.1, 1.0),
    "green": (0.12, 0.7, 0.2, 1.0),
    "blue": (0.12, 0.3, 0.85, 1.0),
}
BIN_SLOTS_Y = (0.15, 0.0, -0.15)
"""Bin slots across the table (world y, m); the middle one is in both arms' reach."""
BIN_X = 0.64
BIN_INNER_HALF = 0.06
DROP_OFFSET = 0.028
"""Pieces are dropped on a 2 x 2 grid of spots in a bin, this far from its centre (m)."""
BIN_WALL = (0.005, 0.03)
"""Bin wall half thickness and height (m)."""
PIECE_SLOTS_X = (0.43, 0.52)
PIECE_SLOTS_ABS_Y = (0.15, 0.24, 0.33, 0.42)
"""Pieces lie on jittered spots of this 2 x 4 grid on each side (world x and |y|, m): at least
7.6 cm apart, so the open fingers reaching for one piece never land on another."""
PIECE_JITTER = 0.006
PARK = (-2.0, 2.0)
"""Where pieces not in play wait (world x, y of the first; the rest in a row)."""
TABLE_CENTER = (rm.TABLE_EDGE_X + 0.3, 0.0)
TABLE_HALF = (0.3, 0.55)
REST_Z = rm.TABLE_HEIGHT + PIECE_HALF


def piece_name(i: int) -> str:
    return f"piece_{i + 1}"


def bin_name(slot: int) -> str:
    return f"bin_{slot + 1}"


def _released(state: SimState, obj: str) -> bool:
    return not any(state.touching(f"{s}_{f}", obj) for s in rm.SIDES for f in ("left_finger_link", "right_finger_link"))


def piece_sorted(state: SimState, index: int) -> bool:
    """Piece ``index`` (0-based) rests inside the bin of its colour and no finger touches it."""
    layout = state.extras.get("sort_layout")
    name = piece_name(index)
    if layout is None or index >= len(layout["pieces"]) or name not in state.object_poses:
        return False
    colour = layout["pieces"][index]
    center = layout["bins"].get(colour)
    if center is None:
        return False
    p = state.object_poses[name]
    inside = abs(float(p[0]) - center[0]) < BIN_INNER_HALF and abs(float(p[1]) - center[1]) < BIN_INNER_HALF
    low = float(p[2]) < rm.TABLE_HEIGHT + BIN_WALL[1] + 3 * PIECE_HALF  # on the floor, or on another piece
    return inside and low and _released(state, name)


def all_sorted(state: SimState) -> bool:
    layout = state.extras.get("sort_layout")
    if layout is None:
        return False
    return all(piece_sorted(state, i) for i in range(len(layout["pieces"])))


class SortWorkpiece(Task):
    """Put each workpiece into the bin of its colour; the number of pieces and colours vary with the seed."""

    name = "sort_workpiece"
    description = "Sort the coloured workpieces on the table into the bins of their colours."
    instruction = "Sort the workpieces into the bins that match their colours."
    max_steps = 2000

    def __init__(self) -> None:
        self.colours_in_play: list[str] = []
        self.piece_colours: list[str] = []
        self.bin_slots: dict[str, int] = {}
        self.n_pieces = MAX_PIECES

    # -- structure ------------------------------------------------------------------------

    def stages(self) -> list[Stage]:
        """``sorted_k``: pieces 1 .. k all in their bins."""

        def upto(k: int) -> Any:
            return lambda s: all(piece_sorted(s, i) for i in range(k + 1))

        return [Stage(f"sorted_{k + 1}", upto(k)) for k in range(self.n_pieces)]

    def subtasks(self) -> list[Subtask]:
        def one(k: int) -> Any:
            return lambda s: piece_sorted(s, k)

        return [
            Subtask(
                f"sort_piece_{k + 1}",
                f"Put workpiece {k + 1} into the bin of its colour.",
                one(k),
                "both",
                20.0,
            )
            for k in range(self.n_pieces)
        ]

    def success(self, state: SimState) -> bool:
        """Every piece in play rests in the bin of its colour, released."""
        return all_sorted(state)

    # -- scene ----------------------------------------------------------------------------

    def add_to_scene(self, spec: Any) -> None:
        spec.add_table(TABLE, TABLE_CENTER, TABLE_HALF)
        wall_t, wall_h = BIN_WALL
        outer = BIN_INNER_HALF + wall_t
        col = f'contype="{rm.STATIC}" conaffinity="{rm.OBJECT | rm.LINK | rm.PAD}"'
        for slot in range(len(BIN_SLOTS_Y)):
            name = bin_name(slot)
            walls = "".join(
                f'<geom name="{name}_wall_{k}" type="box" size="{sx:.4g} {sy:.4g} {wall_h / 2:.4g}" '
                f'pos="{px:.4g} {py:.4g} {wall_h / 2:.4g}" rgba="0.5 0.5 0.5 1" {col}/>'
                for k, (sx, sy, px, py) in enumerate(
                    [
                        (outer, wall_t, 0.0, BIN_INNER_HALF + wall_t),
                        (outer, wall_t, 0.0, -BIN_INNER_HALF - wall_t),
                        (wall_t, BIN_INNER_HALF, BIN_INNER_HALF + wall_t, 0.0),
                        (wall_t, BIN_INNER_HALF, -BIN_INNER_HALF - wall_t, 0.0),
                    ]
                )
            )
            floor = (
                f'<geom name="{name}_floor" type="box" size="{BIN_INNER_HALF:.4g} {BIN_INNER_HALF:.4g} 0.0008" '
                f'pos="0 0 0.0008" rgba="0.5 0.5 0.5 1" contype="0" conaffinity="0"/>'
            )
            spec.add(
                f'<body name="{name}" mocap="true" pos="{BIN_X:.4g} {BIN_SLOTS_Y[slot]:.4g} {rm.TABLE_HEIGHT:.4g}">'
                f"{floor}{walls}</body>"
            )
        for i in range(MAX_PIECES):
            spec.add_free_box(
                piece_name(i),
                (PARK[0], PARK[1] + 0.1 * i, PIECE_HALF),
                (PIECE_HALF, PIECE_HALF, PIECE_HALF),
                mass=0.05,
                rgba="0.5 0.5 0.5 1",
                friction="1.5 0.01 0.0001",
            )

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
        n_colours = int(rng.integers(2, 4))
        colours = [str(c) for c in rng.permutation(list(COLOURS))[:n_colours]]
        slots = [int(s) for s in rng.permutation(len(BIN_SLOTS_Y))[:n_colours]]
        self.colours_in_play = colours
        self.bin_slots = dict(zip(colours, slots))
        self.n_pieces = int(rng.integers(MIN_PIECES, MAX_PIECES + 1))
        piece_colours = list(colours) + [str(rng.choice(colours)) for _ in range(self.n_pieces - n_colours)]
        self.piece_colours = [piece_colours[i] for i in rng.permutation(self.n_pieces)]

        for slot in range(len(BIN_SLOTS_Y)):
            colour = next((c for c, s in self.bin_slots.items() if s == slot), None)
            mocap = int(model.body(bin_name(slot)).mocapid[0])
            if colour is None:
                data.mocap_pos[mocap] = [PARK[0] - 1.0, PARK[1] + 0.5 * slot, 0.0]
                continue
            data.mocap_pos[mocap] = [BIN_X, BIN_SLOTS_Y[slot], rm.TABLE_HEIGHT]
            light = tuple(0.55 + 0.45 * c for c in COLOURS[colour][:3]) + (1.0,)
            model.geom(f"{bin_name(slot)}_floor").rgba = COLOURS[colour]
            for k in range(4):
                model.geom(f"{bin_name(slot)}_wall_{k}").rgba = light

        free = {side: [(x, side * y) for x in PIECE_SLOTS_X for y in PIECE_SLOTS_ABS_Y] for side in (-1.0, 1.0)}
        for side in free:
            free[side] = [free[side][k] for k in rng.permutation(len(free[side]))]
        for i in range(MAX_PIECES):
            jnt = model.joint(f"{piece_name(i)}_joint")
            adr, dadr = int(jnt.qposadr[0]), int(jnt.dofadr[0])
            data.qvel[dadr : dadr + 6] = 0.0
            geom = model.geom(piece_name(i))
            if i >= self.n_pieces:
                data.qpos[adr : adr + 7] = [PARK[0], PARK[1] + 0.1 * i, PIECE_HALF, 1.0, 0.0, 0.0, 0.0]
                geom.rgba = (0.5, 0.5, 0.5, 1.0)
                continue
            colour = self.piece_colours[i]
            geom.rgba = COLOURS[colour]
            bin_y = BIN_SLOTS_Y[self.bin_slots[colour]]
            side = 1.0 if bin_y > 0.01 else -1.0 if bin_y < -0.01 else float(rng.choice([-1.0, 1.0]))
            sx, sy = free[side].pop()
            x = sx + float(rng.uniform(-PIECE_JITTER, PIECE_JITTER))
            y = sy + float(rng.uniform(-PIECE_JITTER, PIECE_JITTER))
            yaw = float(rng.uniform(-math.pi / 4, math.pi / 4))
            data.qpos[adr : adr + 7] = [x, y, REST_Z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]

    def sim_extras(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        """The layout the predicates and the expert read: piece colours in order, bin centre per colour."""
        bins = {c: (BIN_X, BIN_SLOTS_Y[s]) for c, s in self.bin_slots.items()}
        return {
            "sort_layout": {"pieces": list(self.piece_colours), "bins": bins, "n_pieces": self.n_pieces},
            "table_z": rm.TABLE_HEIGHT,
        }

    def controllers(self) -> dict[str, SubtaskController]:
        return {f"sort_piece_{k + 1}": SortPiece(k) for k in range(MAX_PIECES)}


def reaching_arm(y: float) -> str:
    """The arm on the side of world y (the robot is parked at the origin facing +x)."""
    return "left" if y > 0.0 else "right"


def holding_side(ctx: Ctx, obj: str) -> str | None:
    """The arm holding ``obj`` now, if one is."""
    return next((side for side in rm.SIDES if holding(ctx.obs, side) == obj), None)


class SortPiece(ExpertController):
    """Pick piece ``index`` from the top with the arm on its side, drop it into its colour's bin, retreat."""

    def __init__(self, index: int) -> None:
        self.index = index
        super().__init__()

    def _free_spot(self, ctx: Ctx, bx: float, by: float) -> tuple[float, float]:
        """The drop spot of the bin farthest from every other piece already there."""
        assert ctx.obs.sim is not None
        me = piece_name(self.index)
        others = [p[:2] for n, p in ctx.obs.sim.object_poses.items() if n.startswith("piece_") and n != me]
        spots = [(bx + sx * DROP_OFFSET, by + sy * DROP_OFFSET) for sx in (-1, 1) for sy in (-1, 1)]

        def clearance(spot: tuple[float, float]) -> float:
            return min((math.hypot(spot[0] - o[0], spot[1] - o[1]) for o in others), default=1.0)

        return max(spots, key=clearance)

    def plan(self, ctx: Ctx) -> list[Phase]:
        assert ctx.obs.sim is not None
        layout = ctx.obs.sim.extras["sort_layout"]
        if self.index >= len(layout["pieces"]):
            raise ValueError(
                f"sort_piece_{self.index + 1} asked for, but this layout has only {len(layout['pieces'])} pieces "
                f"(sort_piece_1 .. sort_piece_{len(layout['pieces'])})"
            )
        name = piece_name(self.index)
        table_z = float(ctx.obs.sim.extras["table_z"])
        bx, by = layout["bins"][layout["pieces"][self.index]]
        start = ctx.obs.sim.object_poses[name]
        side = holding_side(ctx, name) or reaching_arm(float(start[1]))
        other = "right" if side == "left" else "left"

        def over_piece(dz: float) -> Any:
            def target(c: Ctx) -> tuple[np.ndarray, np.ndarray]:
                assert c.obs.sim is not None
                p = c.obs.sim.object_poses[name]
                # A cube looks the same every quarter turn: grasp across the faces nearest the arm's heading.
                yaw = wrap(quat_yaw(p[3:]) + math.pi / 4) % (math.pi / 2) - math.pi / 4
                return np.array([p[0], p[1], float(p[2]) + dz]), top_down_quat(yaw)

            return target

        spot = self._free_spot(ctx, bx, by)

        def over_bin(height: float) -> Any:
            return lambda c: (np.array([spot[0], spot[1], table_z + height]), top_down_quat(0.0))

        if holding(ctx.obs, side) == name:
            pick: list[Phase] = [ArmJoints(other)]  # already in hand (a skill may start anywhere)
        else:
            pick = [
                Together(ArmJoints(other), Grip({side: OPEN}, ramp=3, hold=2, profile=smoothstep)),
                ArmTo(side, over_piece(0.10), speed=0.35),
                ArmLine(side, over_piece(0.006), speed=0.12),
                Grip({side: CLOSED}, ramp=12, hold=8, profile=smoothstep),
            ]
        return [
            *pick,
            ArmLine(side, over_piece(0.12), speed=0.2),
            ArmTo(side, over_bin(0.12), speed=0.35),
            ArmLine(side, over_bin(0.075), speed=0.12),
            Grip({side: OPEN}, ramp=7, hold=5, profile=smoothstep),
            ArmLine(side, over_bin(0.14), speed=0.25),
            ArmJoints(side),
            Wait(5),
        ]
