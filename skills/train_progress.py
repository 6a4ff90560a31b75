"""A line per checkpoint for trainings that run without a progress bar (``--no-progress``, logs).

Hours of training otherwise leave a log silent. Every policy family's training loop calls
:func:`log_checkpoint` when it saves; the lines go to the ``skills.progress`` logger, which the
CLI turns on (INFO) when it turns the bar off.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

LOGGER = "skills.progress"
log = logging.getLogger(LOGGER)


def _duration(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes} min" if minutes < 90 else f"{minutes / 60:.1f} h"


def log_checkpoint(out: Path, step: int, total: int, loss: float, start: int, started: float) -> None:
    """Log the step, loss, pace and time left of the training into ``out`` (named by its folder's
    last three parts: ``clean_trash_e2e/round_1/skill``): ``step`` of ``total`` is reached, and the
    run began at step ``start`` at ``time.perf_counter()`` ``started`` (a resumed run is paced
    from where it began)."""
    name = "/".join(out.parts[-3:])
    done = step - start
    per_step = (time.perf_counter() - started) / done if done > 0 else float("nan")
    left = f", about {_duration(per_step * (total - step))} left" if done > 0 and step < total else ""
    log.info("%s: step %d of %d, loss %.4f, %.2f s a step%s", name, step, total, loss, per_step, left)
