"""The transition log: every node status change as a ``TransitionEvent``, in memory, to listeners,
and to a JSONL file that survives a crash.

Each event is handed to the operating system in one ``write`` (an unbuffered file, one line per
call) before ``emit`` returns, so an event logged before a process is killed is in the file
afterwards, whole. ``fsync`` (surviving a power loss
too) runs by default on a small background thread so that a slow disk never stalls the 50 Hz
tick, as a group commit: every ``fsync_interval_s`` (0.1 s) one fsync covers all events written
since the last (an fsync costs 0.1-0.5 ms of CPU, so one every 20 ms tick would take 1-2 % of a
core; ``emit`` itself takes no lock and wakes no thread). An event is on disk at most
``fsync_interval_s`` plus one fsync after it was logged, and every event is on disk when
``close`` returns.
"""

from __future__ import annotations

import io
import json
import logging
import os
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

log = logging.getLogger(__name__)

TRANSITION_FORMAT_VERSION = 1

Listener = Callable[["TransitionEvent"], None]


_NUMBERS = ConfigDict(ser_json_inf_nan="strings")
"""NaN and infinities are written as "NaN" / "Infinity" strings (JSON has no such numbers) and read
back as floats: a NaN score or joint reading survives the round trip."""


def _null_as_nan(value: Any) -> Any:
    """Logs written before NaN was kept hold null where a number was NaN: read it as NaN."""
    if value is None:
        return float("nan")
    if isinstance(value, list):
        return [_null_as_nan(v) for v in value]
    return value


class CheckRecord(BaseModel):
    """A checker verdict as logged."""

    model_config = _NUMBERS

    done: bool
    score: float = 0.0
    reason: str = ""

    _score = field_validator("score", mode="before")(_null_as_nan)


class StateRecord(BaseModel):
    """The state s_t at a subtask boundary (the paper's step-wise saving)."""

    model_config = _NUMBERS

    t: float
    qpos: list[float]
    ee_quat: list[list[float]]
    base_pose: list[float]

    _numbers = field_validator("t", "qpos", "ee_quat", "base_pose", mode="before")(_null_as_nan)


class ActionRecord(BaseModel):
    """The action a_t at a subtask boundary: the last command the skill produced."""

    model_config = _NUMBERS

    qpos: list[float]
    base_vel: list[float]

    _numbers = field_validator("qpos", "base_vel", mode="before")(_null_as_nan)


class TransitionEvent(BaseModel):
    """One status change of one tree node."""

    model_config = _NUMBERS

    version: int = TRANSITION_FORMAT_VERSION
    run_id: str
    seq: int
    tick: int
    sim_time: float
    wall_time: float
    """Seconds since the run started (monotonic clock)."""
    node_path: str
    node_name: str
    node_type: str = ""
    skill: str | None = None
    args: dict[str, Any] = Field(default_factory=dict)
    from_status: str
    to_status: str
    reason: str = ""
    duration_s: float | None = None
    """For a node that finished or was preempted: how long it ran (sim time in lockstep)."""
    check: CheckRecord | None = None
    state: StateRecord | None = None
    action: ActionRecord | None = None


class TransitionLog:
    """Collects transition events: an in-memory list, listeners, and optionally a JSONL file.

    ``fsync``: ``"background"`` (default) fsyncs on a helper thread, at most once per
    ``fsync_interval_s`` (module docstring), ``"sync"`` fsyncs inside ``emit``, ``"off"`` only
    flushes (still safe against a killed process).
    """

    def __init__(
        self,
        path: str | Path | None = None,
        listeners: list[Listener] | None = None,
        fsync: Literal["background", "sync", "off"] = "background",
        keep_in_memory: bool = True,
        fsync_interval_s: float = 0.1,
    ) -> None:
        if fsync not in ("background", "sync", "off"):
            raise ValueError(f"fsync must be 'background', 'sync' or 'off', got {fsync!r}")
        if not fsync_interval_s > 0:
            raise ValueError(f"fsync_interval_s must be > 0 seconds, got {fsync_interval_s!r}")
        self.path: Path | None = Path(path) if path is not None else None
        self.events: list[TransitionEvent] = []
        self._listeners: list[Listener] = list(listeners or [])
        self._keep = keep_in_memory
        self._fsync = fsync
        self._file: io.FileIO | None = None
        self._fsync_interval_s = float(fsync_interval_s)
        self._dirty = False
        """Written since the last fsync (a plain flag: ``emit`` takes no lock, wakes no thread)."""
        self._closed = threading.Event()
        """Set by ``close``: the fsync thread stops waiting out its interval."""
        self._closing = False
        self._thread: threading.Thread | None = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = io.FileIO(self.path, "a")  # unbuffered: each line is one write; closed in close()
            if fsync == "background":
                self._thread = threading.Thread(target=self._fsync_loop, name="transition-fsync", daemon=True)
                self._thread.start()

    def add_listener(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def remove_listener(self, listener: Listener) -> None:
        """Remove one registration of ``listener`` (no error when it is not registered)."""
        if listener in self._listeners:
            self._listeners.remove(listener)

    def emit(self, event: TransitionEvent) -> None:
        """Record one event: memory, file (written and flushed now), then listeners."""
        if self._keep:
            self.events.append(event)
        f = self._file
        if f is not None:
            _write_all(f, event.__pydantic_serializer__.to_json(event, exclude_none=True) + b"\n")
            if self._fsync == "sync":
                os.fsync(f.fileno())
            elif self._fsync == "background":
                self._dirty = True
        for listener in self._listeners:
            try:
                listener(event)
            except Exception:  # a broken listener must not stop the robot's control loop
                log.exception("transition listener %r raised; continuing", listener)

    def _fsync_loop(self) -> None:
        """Every ``fsync_interval_s``: one fsync if anything was written since the last."""
        while not self._closed.wait(self._fsync_interval_s):
            if not self._dirty:
                continue
            self._dirty = False  # cleared first: a write during the fsync gets the next one
            f = self._file
            if f is None or self._closing:
                return  # close() fsyncs the rest itself
            try:
                os.fsync(f.fileno())
            except (OSError, ValueError):
                return

    def flush(self) -> None:
        """Fsync the file now (every event is already written)."""
        f = self._file
        if f is not None and not f.closed:
            os.fsync(f.fileno())

    def close(self) -> None:
        """Flush, fsync and close the file (idempotent)."""
        f = self._file
        if f is None:
            return
        self._closing = True
        try:
            self.flush()
        finally:
            self._file = None
            self._closed.set()
            if self._thread is not None:
                self._thread.join(timeout=2.0)
            f.close()

    def __enter__(self) -> TransitionLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _write_all(f: io.FileIO, data: bytes) -> None:
    """Write ``data`` whole (a regular file takes it in one call; a short write is continued)."""
    view = memoryview(data)
    while view:
        n = f.write(view)
        if not n:
            raise OSError(f"could not write the transition log {f.name!r}")
        view = view[n:]


@contextmanager
def run_log(
    shared: TransitionLog | None,
    log_dir: str | Path | None,
    run_id: str,
    listeners: list[Listener] | None = None,
) -> Iterator[TransitionLog]:
    """The log one run writes to, with ``listeners`` registered for that run only.

    ``shared`` when given (flushed afterwards, left open for the next run); else a new one, in a
    file ``<log_dir>/<run_id>.transitions.jsonl`` or in memory, closed afterwards."""
    own = shared is None
    if shared is not None:
        tlog = shared
    elif log_dir is not None:
        tlog = TransitionLog(Path(log_dir) / f"{run_id}.transitions.jsonl")
    else:
        tlog = TransitionLog(None)
    for listener in listeners or ():
        tlog.add_listener(listener)
    try:
        yield tlog
    finally:
        for listener in listeners or ():
            tlog.remove_listener(listener)
        try:
            if own:
                tlog.close()
            else:
                tlog.flush()
        except Exception:
            log.exception("closing the transition log raised")


def read_transitions(path: str | Path) -> list[TransitionEvent]:
    """Read a transition JSONL file; a torn last line (a crash mid-write) is skipped with a warning."""
    events: list[TransitionEvent] = []
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            raw = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                log.warning("%s: skipping a torn last line", path)
                continue
            raise ValueError(f"{path}:{i + 1}: not a JSON transition event") from None
        if raw.get("version") != TRANSITION_FORMAT_VERSION:
            raise ValueError(
                f"{path}:{i + 1}: transition format version {raw.get('version')!r}; "
                f"this library reads version {TRANSITION_FORMAT_VERSION}"
            )
        events.append(TransitionEvent.model_validate(raw))
    return events
