"""SIGINT and SIGTERM for every ``robomatch`` command: both interrupt the main thread the same way
(a ``KeyboardInterrupt``), so every ``finally`` that stops a robot or closes a log runs; only the
exit status tells them apart (130 and 143, the shell's 128 + signal number).

A signal handler runs between two bytecodes of the main thread, which may be inside a weakref
callback or a ``__del__`` that the garbage collector started: an exception raised there is
"ignored" (printed as a traceback and dropped), so the interrupt would be lost. It may also be
inside a ctypes argument conversion (PyOpenGL's ``from_param``, during offscreen rendering),
where ctypes turns it into ``ctypes.ArgumentError`` and the run would fail instead of being
interrupted. The handler sees both and delivers the signal again a few milliseconds later."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

from robomatch_bt.result import Terminated, interruption

__all__ = ["EXIT_CODES", "Terminated", "exit_code", "interrupt_on_sigterm", "signal_name"]

REDELIVER_S = 0.005
"""How long an interrupt that landed in a callback waits before it is delivered again."""


STACK_DEPTH = 64
"""Frames looked through for a callback that would drop the interrupt (the whole stack, in practice)."""


def _in_ignored_callback(frame: FrameType | None) -> bool:
    """True when ``frame`` or any of its callers is a weakref callback or a ``__del__``, where Python
    drops any exception raised (however deep below it), a ctypes argument conversion
    (``from_param``, PyOpenGL's wrappers), where ctypes replaces it with ``ArgumentError``, or this
    handler itself: a redelivered signal can land while the first one is still starting its timer
    thread, inside that callback."""
    for _ in range(STACK_DEPTH):
        if frame is None:
            return False
        code = frame.f_code
        if code is _on_signal.__code__ or code.co_name in ("__del__", "from_param"):
            return True
        if code.co_filename.endswith(("weakref.py", "_weakrefset.py")) or f"{os.sep}OpenGL{os.sep}" in code.co_filename:
            return True
        frame = frame.f_back
    return False


def _on_signal(signum: int, frame: FrameType | None) -> None:
    if _in_ignored_callback(frame):
        threading.Timer(REDELIVER_S, os.kill, (os.getpid(), signum)).start()
        return
    raise interruption("SIGTERM" if signum == signal.SIGTERM else "SIGINT")


@contextmanager
def interrupt_on_sigterm() -> Iterator[None]:
    """Within the block, SIGTERM raises ``Terminated`` in the main thread (like Ctrl-C does), and
    neither signal is lost in a callback (module docstring). An ignored SIGINT (a background job
    of a non-interactive shell) stays ignored."""
    try:
        previous = signal.signal(signal.SIGTERM, _on_signal)
    except ValueError:  # not the main thread (e.g. a command run from a test's thread): leave it
        yield
        return
    previous_int = signal.getsignal(signal.SIGINT)
    if previous_int is signal.default_int_handler:
        signal.signal(signal.SIGINT, _on_signal)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
        if previous_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, previous_int)


def signal_name(exc: BaseException) -> str:
    """'SIGTERM' or 'SIGINT' for an interrupt raised by ``interrupt_on_sigterm`` or Ctrl-C."""
    return "SIGTERM" if isinstance(exc, Terminated) else "SIGINT"


def exit_code(exc: BaseException) -> int:
    return 143 if isinstance(exc, Terminated) else 130


EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}
