"""Render simulated cameras only on the ticks someone looks at them."""

from __future__ import annotations

from typing import Any

from hardware.interface import RobotBase


class RenderEvery(RobotBase):
    """Wraps a ``SimRobot``: images on tick 0 (the planner's look) and every ``every``-th tick after.

    The scripted experts act on privileged state and need no pixels; rendering every tick would
    make a run several times slower for nothing. ``every=0`` renders tick 0 only. Do not use it
    under policies that read images every tick (learned skills).
    """

    def __init__(self, robot: Any, every: int) -> None:
        self.robot = robot
        self.every = every
        self.ticks = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.robot, name)

    @property
    def spec(self) -> Any:
        return self.robot.spec

    def connect(self) -> None:
        self.robot.connect()

    def observe(self) -> Any:
        # Tick 0 is the planner's look at the scene; after that every ``every``-th tick.
        self.robot.render_images = self.ticks == 0 or (self.every > 0 and self.ticks % self.every == 0)
        return self.robot.observe()

    def act(self, action: Any) -> None:
        self.robot.act(action)
        self.ticks += 1

    def stop(self) -> None:
        self.robot.stop()

    def disconnect(self) -> None:
        self.robot.disconnect()
