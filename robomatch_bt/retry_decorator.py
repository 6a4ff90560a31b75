"""``Retry``: run the child again after a failure, starting the next attempt in the same tick.

py_trees' own ``Retry`` returns RUNNING on a failure and restarts the child on the next tick, so
between two attempts there is one control step in which no skill commands the robot (the arms
hold, the base stops for 20 ms). Here the failed child is restarted and ticked again at once:
the next attempt's first action goes out in the tick the last attempt failed.
"""

from __future__ import annotations

from collections.abc import Iterator

import py_trees
from py_trees.common import Status


class Retry(py_trees.decorators.Decorator):
    """SUCCESS when an attempt succeeds; FAILURE after ``num_failures`` failed attempts."""

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, num_failures: int) -> None:
        super().__init__(name=name, child=child)
        if num_failures < 1:
            raise ValueError(f"num_failures must be >= 1, got {num_failures}")
        self.num_failures = num_failures
        self.failures = 0

    def initialise(self) -> None:
        self.failures = 0

    def tick(self) -> Iterator[py_trees.behaviour.Behaviour]:
        if self.status is not Status.RUNNING:
            self.initialise()
        yield from self.decorated.tick()
        # a failed attempt with tries left: restart the child now, in this tick
        while self.decorated.status is Status.FAILURE and self.failures + 1 < self.num_failures:
            self.failures += 1
            self.feedback_message = f"attempt {self.failures} of {self.num_failures} failed; trying again"
            yield from self.decorated.tick()  # a finished child re-initialises on its next tick
        new_status = self.update()
        if new_status is not Status.RUNNING:
            self.stop(new_status)
        self.status = new_status
        yield self

    def update(self) -> Status:
        child = self.decorated.status
        if child is Status.FAILURE:
            self.failures += 1
            self.feedback_message = f"final failure ({self.failures} of {self.num_failures} attempts)"
            return Status.FAILURE
        if child is Status.SUCCESS:
            self.feedback_message = f"succeeded after {self.failures} failed attempt(s)"
            return Status.SUCCESS
        self.feedback_message = f"running ({self.failures} of {self.num_failures} attempts failed)"
        return Status.RUNNING
