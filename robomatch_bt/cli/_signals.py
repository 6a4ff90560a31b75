"""SIGINT and SIGTERM for every ``robomatch`` command: both interrupt the main thread the same way
(a ``KeyboardInterrupt``), so every ``finally`` that stops a robot or closes a log runs; only the
exit status tells them apart (130 and 143, the shell's 128 + signal number)."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

from robomatch_bt.result import Terminated

__all__ = ["EXIT_CODES", "Terminated", "exit_code", "interrupt_on_sigterm", "signal_name"]


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Terminated("SIGTERM")


@contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """Within the block, SIGTERM raises ``Terminated`` in the main thread (like Ctrl-C does)."""
    try:
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (e.g. a command run from a test's thread): leave it
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def signal_name(exc: BaseException) -> str:
    """'SIGTERM' or 'SIGINT' for an interrupt raised by ``interrupt_on_sigterm`` or Ctrl-C."""
    return "SIGTERM" if isinstance(exc, Terminated) else "SIGINT"


def exit_code(exc: BaseException) -> int:
    return 143 if isinstance(exc, Terminated) else 130


EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}
