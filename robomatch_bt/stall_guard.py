"""A watchdog that runs while the control loop is stuck: it stops the robot from its own thread.

In real-time mode a policy (or a driver) that blocks for two seconds would leave the robot
uncommanded, still moving on its last command, for those two seconds: the loop can only notice
when the call returns. ``StallGuard`` is kicked at the start of every control step; when no kick
has come for ``limit_s`` it calls ``stop`` (``robot.stop()``) from its thread, once, and records
why. The loop, when it gets control back, sees ``tripped`` and ends the run without commanding
the robot again. Lockstep (simulated) runs have no wall clock to stall against and use none.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

log = logging.getLogger(__name__)


class StallGuard:
    """Calls ``stop`` once if ``kick`` is not called for ``limit_s`` seconds (see the module docstring)."""

    def __init__(self, stop: Callable[[], None], limit_s: float, poll_s: float | None = None) -> None:
        if limit_s <= 0:
            raise ValueError(f"limit_s must be positive, got {limit_s}")
        self._stop = stop
        self.limit_s = float(limit_s)
        self._poll = poll_s if poll_s is not None else min(0.01, self.limit_s / 10)
        self._last = time.monotonic()
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._paused = False
        self.tripped: str | None = None
        """Why the guard stopped the robot (None while it has not)."""
        self.stopped_at: float | None = None
        """``time.monotonic()`` when it called ``stop``."""

    def start(self) -> None:
        self._last = time.monotonic()
        self._thread = threading.Thread(target=self._watch, name="robomatch-stall-guard", daemon=True)
        self._thread.start()

    def kick(self) -> None:
        """The loop is alive: a control step starts now."""
        self._last = time.monotonic()

    @contextmanager
    def paused(self) -> Iterator[None]:
        """Not watching within the block (a replan: the robot is stopped meanwhile by the caller)."""
        self._paused = True
        try:
            yield
        finally:
            self._last = time.monotonic()
            self._paused = False

    def close(self) -> None:
        self._closed.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)

    def _watch(self) -> None:
        while not self._closed.wait(self._poll):
            silent = time.monotonic() - self._last
            if silent > self.limit_s and self.tripped is None and not self._paused:
                self.tripped = f"control loop stalled for more than {self.limit_s:g} s (watchdog); robot stopped"
                self.stopped_at = time.monotonic()
                log.error("%s", self.tripped)
                try:
                    self._stop()
                except Exception:
                    log.exception("robot.stop() from the stall guard raised")
                return
