"""What the phases of one expert controller share: the command being built, kinematics, the observation.

The kinematics are the controller's own copy of the bare robot (``hardware.sim.ik.ArmKinematics``,
one compiled model per process, one ``MjData`` per controller), never the simulation's model, so
a controller plans from an observation alone. Poses are (world position, w-first quaternion) of
a gripper's ``<side>_grip`` site, the pinch point between its finger pads.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from hardware.interface import FloatArray, Observation
from hardware.sim import model as rm
from hardware.sim.ik import ArmKinematics
from hardware.sim.tasks.expert.geometry import flipped

if TYPE_CHECKING:
    import mujoco

SIDES = rm.SIDES
OPEN = 1.0
CLOSED = 0.0
SHUT = 0.3
"""An empty gripper measured less open than this is taken as shut (closed on nothing); more, as open."""

FINGERS = ("left_finger_link", "right_finger_link")


@cache
def _bare_robot() -> mujoco.MjModel:
    """The robot without a task scene, compiled once per process (every controller has its own MjData)."""
    return rm.build_model(None)


def kinematics() -> ArmKinematics:
    """A fresh kinematic copy of the robot for one controller."""
    return ArmKinematics(_bare_robot())


def holding(obs: Observation, side: str) -> str | None:
    """The free object both fingers of ``side`` touch in ``obs.sim``, if any."""
    if obs.sim is None:
        return None
    for name in obs.sim.object_poses:
        if all(obs.sim.touching(f"{side}_{f}", name) for f in FINGERS):
            return name
    return None


def touching(obs: Observation, side: str) -> bool:
    """True when a finger of ``side`` touches a free object in ``obs.sim``."""
    if obs.sim is None:
        return False
    return any(obs.sim.touching(f"{side}_{f}", name) for name in obs.sim.object_poses for f in FINGERS)


def initial_grip(obs: Observation, side: str) -> float:
    """The command a controller starting from ``obs`` gives a gripper until a phase moves it.

    A gripper with a finger on an object keeps squeezing (it holds it, or has it by one finger);
    an empty one opens unless it is shut, so a gripper left half open grabs nothing new.
    """
    if touching(obs, side):
        return CLOSED
    return OPEN if float(obs.qpos[7 * SIDES.index(side) + 6]) > SHUT else CLOSED


class Ctx:
    """The command being built, the kinematics and the latest observation, shared by a plan's phases."""

    def __init__(self, kin: ArmKinematics, obs: Observation) -> None:
        self.kin = kin
        self.obs = obs
        self.cmd = np.asarray(obs.qpos, dtype=np.float64).copy()
        for side in SIDES:
            self.set_grip(side, initial_grip(obs, side))
        self.base_vel = np.zeros(2)
        """The base command of this step (v m/s, omega rad/s); zero unless a phase drives."""

    @property
    def base_pose(self) -> FloatArray:
        return np.asarray(self.obs.base_pose, dtype=np.float64)

    def arm(self, side: str) -> FloatArray:
        """The six commanded joints of one arm."""
        i = SIDES.index(side)
        return self.cmd[7 * i : 7 * i + 6].copy()

    def set_arm(self, side: str, q: FloatArray) -> None:
        i = SIDES.index(side)
        self.cmd[7 * i : 7 * i + 6] = q

    def grip(self, side: str) -> float:
        """The commanded gripper opening (0 closed, 1 open)."""
        return float(self.cmd[7 * SIDES.index(side) + 6])

    def set_grip(self, side: str, g: float) -> None:
        self.cmd[7 * SIDES.index(side) + 6] = g

    def commanded_pose(self, side: str) -> tuple[FloatArray, FloatArray]:
        """Grip-site position and orientation that the current joint command asks for."""
        return self.kin.fk(side, self.arm(side), self.base_pose)

    def measured_pose(self, side: str) -> tuple[FloatArray, FloatArray]:
        """Grip-site position and orientation of the measured joints."""
        i = SIDES.index(side)
        return self.kin.fk(side, self.obs.qpos[7 * i : 7 * i + 6], self.base_pose)

    def object(self, name: str) -> FloatArray:
        """Privileged pose (position, w-first quaternion) of a free object."""
        assert self.obs.sim is not None
        return np.asarray(self.obs.sim.object_poses[name], dtype=np.float64)

    def ik(
        self,
        side: str,
        pos: FloatArray,
        quat: FloatArray | None,
        max_iter: int = 200,
        pos_tol: float = 2e-4,
        rot_tol: float = 2e-3,
    ) -> FloatArray:
        """Six joints for a grip-site pose (any orientation if ``quat`` is None), nearest the current command."""
        res = self.kin.solve(
            side,
            pos,
            quat,
            q_init=self.arm(side),
            base_pose=self.base_pose,
            max_iter=max_iter,
            pos_tol=pos_tol,
            rot_tol=rot_tol,
        )
        return res.q

    def solve(
        self, side: str, pos: FloatArray, quat: FloatArray, symmetric: bool = True
    ) -> tuple[FloatArray, FloatArray]:
        """Six joints for a grip-site pose found by a wider search, and the orientation they reach.

        Several IK seeds are tried (and, if ``symmetric``, both finger orderings of the grasp);
        an accurate solution with the least joint travel from the current command wins.
        """
        now = self.arm(side)
        best: tuple[float, FloatArray, FloatArray] | None = None
        for target in (quat, flipped(quat)) if symmetric else (quat,):
            for seed in self.seeds(side, pos):
                res = self.kin.solve(
                    side, pos, target, q_init=seed, base_pose=self.base_pose, pos_tol=3e-4, rot_tol=3e-3
                )
                score = res.pos_err * 100.0 + res.rot_err * 10.0 + 0.02 * float(np.abs(res.q - now).sum())
                if best is None or score < best[0]:
                    best = (score, res.q, target)
        assert best is not None
        return best[1], best[2]

    def seeds(self, side: str, pos: FloatArray) -> list[FloatArray]:
        """IK starting points: the current command, and a posture pointing the arm at the target."""
        mount = rm.base_to_world(self.base_pose, rm.arm_mount(side))
        heading = math.atan2(float(pos[1] - mount[1]), float(pos[0] - mount[0])) - float(self.base_pose[2])
        out = [self.arm(side)]
        for roll in (0.0, math.pi / 2, -math.pi / 2, math.pi):
            out.append(np.array([heading, 0.0, 0.2, 0.0, 1.2, roll]))
        return out


Goal = Callable[[Ctx], tuple[FloatArray, "FloatArray | None"]]
"""A gripper goal read from the context when its phase begins: world position and w-first
quaternion (None: keep the orientation the command has)."""
