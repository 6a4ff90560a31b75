"""The library's own log records in a Rerun recording, as a text log beside the run.

rerun-sdk ships ``rr.LoggingHandler``, but it writes to the process's global (or thread-local)
recording; a ``RerunSink`` writes to a recording stream of its own, so records go through this
handler instead. Each record lands at ``logs/<logger name>`` (``logs/robomatch_bt/executive``),
on the timelines the logging thread has set: the control loop's records sit on the tick they
happened at.

The handler listens on the four packages' loggers (``hardware``, ``skills``, ``planners``,
``robomatch_bt``) at ``level`` (INFO by default). Where a logger would drop such records (the
CLI leaves the root at WARNING), ``attach`` lowers that logger's level and raises the root's
handlers without a level of their own to the level they had in effect, so what a terminal
prints does not change; ``detach`` puts every level back.
"""

from __future__ import annotations

import logging
from typing import Any

PACKAGES = ("hardware", "skills", "planners", "robomatch_bt")
"""The loggers whose records a recording gets."""

LOGS = "logs"


class RerunLogHandler(logging.Handler):
    """Forwards log records to one Rerun recording stream as ``TextLog`` entries."""

    def __init__(
        self,
        rec: Any,
        prefix: str = LOGS,
        level: int = logging.INFO,
        loggers: tuple[str, ...] = PACKAGES,
    ) -> None:
        super().__init__(level)
        import rerun as rr

        self._rr = rr
        self.rec = rec
        self.prefix = prefix
        self.loggers = loggers
        self.records = 0
        self._levels: dict[str, int] = {}
        self._handler_levels: list[tuple[logging.Handler, int]] = []
        self._attached = False

    def emit(self, record: logging.LogRecord) -> None:
        rr = self._rr
        try:
            path = "/".join(part for part in record.name.split(".") if part) or "root"
            text = record.getMessage()
            if record.exc_info and record.exc_info[0] is not None:
                text += "\n" + logging.Formatter().formatException(record.exc_info)
            level = {
                logging.CRITICAL: "CRITICAL",
                logging.ERROR: "ERROR",
                logging.WARNING: "WARN",
                logging.INFO: "INFO",
                logging.DEBUG: "DEBUG",
            }.get(record.levelno, record.levelname)
            self.rec.log(f"{self.prefix}/{path}", rr.TextLog(text, level=level))
            self.records += 1
        except Exception:  # a log record must never break the code that logged it
            self.handleError(record)

    def attach(self) -> None:
        """Start listening on the packages' loggers (idempotent)."""
        if self._attached:
            return
        self._attached = True
        root = logging.getLogger()
        lowered = False
        for name in self.loggers:
            logger = logging.getLogger(name)
            logger.addHandler(self)
            if logger.getEffectiveLevel() > self.level:
                self._levels[name] = logger.level
                logger.setLevel(self.level)
                lowered = True
        if lowered:
            # Records now reach the root's handlers below the level that used to stop them:
            # hold those handlers to that level so a terminal prints what it printed before.
            threshold = root.getEffectiveLevel()
            for handler in root.handlers:
                if handler.level == logging.NOTSET:
                    self._handler_levels.append((handler, handler.level))
                    handler.setLevel(threshold)

    def detach(self) -> None:
        """Stop listening and put every level back (idempotent)."""
        if not self._attached:
            return
        self._attached = False
        for name in self.loggers:
            logging.getLogger(name).removeHandler(self)
        for name, level in self._levels.items():
            logging.getLogger(name).setLevel(level)
        for handler, level in self._handler_levels:
            handler.setLevel(level)
        self._levels.clear()
        self._handler_levels.clear()
