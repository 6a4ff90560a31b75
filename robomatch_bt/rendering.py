"""Render simulated cameras only on the ticks someone looks at them."""

from __future__ import annotations

from typing import Any

from hardware.interface import Action, Observation, RobotWrapper


class RenderEvery(RobotWrapper):
    """Wraps a ``SimRobot``: images on tick 0 (the planner's look) and every ``every``-th tick after.

    The scripted experts act on privileged state and need no pixels; rendering every tick would
    make a run several times slower for nothing. ``every=0`` renders tick 0 only. Do not use it
    under policies that read images every tick (learned skills).
    """

    def __init__(self, robot: Any, every: int) -> None:
        if not hasattr(robot, "render_images"):
            raise TypeError(f"RenderEvery wraps a simulated robot with render_images, not {type(robot).__name__}")
        super().__init__(robot)
        self.sim: Any = robot
        self.every = every
        self.ticks = 0

    def observe(self) -> Observation:
        # Tick 0 is the planner's look at the scene; after that every ``every``-th tick.
        self.sim.render_images = self.ticks == 0 or (self.every > 0 and self.ticks % self.every == 0)
        return self.robot.observe()

    def act(self, action: Action) -> None:
        self.robot.act(action)
        self.ticks += 1
