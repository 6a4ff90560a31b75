"""The scripted experts' engine, shared by every task's controllers.

An expert controller (``controller.ExpertController``) is a plan of phases (``phases``) made
from the first observation it gets and replanned from the state it finds while its subtask is
not done; the phases share a context (``context.Ctx``: the command being built, a private
kinematic copy of the robot, the observation). Orientations are w-first quaternions
(``geometry``), as everywhere in ``hardware.sim``.
"""

from hardware.sim.tasks.expert.context import CLOSED, OPEN, Ctx, Goal, holding
from hardware.sim.tasks.expert.controller import ExpertController
from hardware.sim.tasks.expert.geometry import box_finger_axis, down_quat, flipped, quat_to_mat, quat_yaw
from hardware.sim.tasks.expert.phases import (
    ArmJoints,
    ArmLine,
    ArmTo,
    Call,
    Drive,
    Grip,
    Line,
    Move,
    Phase,
    Servo,
    Together,
    Wait,
    linear,
    min_jerk,
    smoothstep,
)

__all__ = [
    "CLOSED",
    "OPEN",
    "ArmJoints",
    "ArmLine",
    "ArmTo",
    "Call",
    "Ctx",
    "Drive",
    "ExpertController",
    "Goal",
    "Grip",
    "Line",
    "Move",
    "Phase",
    "Servo",
    "Together",
    "Wait",
    "box_finger_axis",
    "down_quat",
    "flipped",
    "holding",
    "linear",
    "min_jerk",
    "quat_to_mat",
    "quat_yaw",
    "smoothstep",
]
