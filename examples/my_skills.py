"""A skill of your own, outside the repository, for every ``robomatch`` command.

    robomatch skills list --plugin my_skills:skills
    robomatch run-tree my_tree.json --plugin my_skills:skills --task transfer_cube

``skills()`` returns the skills to add (a ``Skill``, a list of them, or a ``SkillLibrary``). Put
this file next to where you run ``robomatch`` (or anywhere, as ``--plugin path/to/my_skills.py:skills``),
or ship it in a package with an entry point so it is always there:

    [project.entry-points."robomatch.skills"]
    my_skills = "my_package.my_skills:skills"
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, Field

from robomatch_bt import Action, Check, Observation, Policy, Skill, SkillSpec, SuccessChecker

RIGHT_WRIST_ROTATE = 12
"""Index of the right arm's wrist_rotate in ``Observation.qpos`` (left arm 0-6, right arm 7-13)."""


class WaveArgs(BaseModel):
    angle: float = Field(default=0.4, ge=-1.0, le=1.0, description="how far to turn the wrist (rad)")


class TurnWrist(Policy):
    """Moves the right wrist towards ``angle`` from where it was when the skill started."""

    def reset(self, args: BaseModel) -> None:
        self.angle = float(getattr(args, "angle", 0.4))
        self.goal: float | None = None

    def act(self, obs: Observation) -> Action:
        if self.goal is None:
            self.goal = float(obs.qpos[RIGHT_WRIST_ROTATE]) + self.angle
        target = obs.qpos.copy()
        step = np.clip(self.goal - target[RIGHT_WRIST_ROTATE], -0.02, 0.02)  # 1 rad/s at 50 Hz
        target[RIGHT_WRIST_ROTATE] += step
        return Action(qpos=target, base_vel=np.zeros(2))


class WristTurned(SuccessChecker):
    """Done when the right wrist has turned by ``angle`` (within 0.03 rad)."""

    def reset(self, args: BaseModel) -> None:
        self.angle = float(getattr(args, "angle", 0.4))
        self.start: float | None = None

    def check(self, obs: Observation) -> Check:
        q = float(obs.qpos[RIGHT_WRIST_ROTATE])
        if self.start is None:
            self.start = q
        error = abs(self.start + self.angle - q)
        return Check(done=error < 0.03, score=max(0.0, 1.0 - error), reason=f"wrist {error:.3f} rad from its goal")


def skills() -> list[Skill]:
    wave = Skill(
        spec=SkillSpec(
            name="wave_right_wrist",
            description="Turn the right wrist by a small angle, as a greeting.",
            args=WaveArgs,
            arms="right",
            timeout_s=5.0,
        ),
        policy=TurnWrist(),
        checker=WristTurned(),
    )
    return [wave]
