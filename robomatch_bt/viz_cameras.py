"""Camera frames for the recording that the run itself does not render.

A simulated run renders only the cameras its skills read (the scripted experts read none, the
planner looks through ``cam_high``), so a recording of it would leave the wrist views empty.
``ExtraCameras`` renders, for the recording alone, every camera of the simulated robot's model
that the observation lacks: at a reduced rate and size, from its own renderer, so the
observation the skills see is unchanged and the run stays fast. A real robot's observation
carries all its cameras already; nothing is rendered for it.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)


def model_cameras(model: Any) -> tuple[str, ...]:
    """The named cameras of a MuJoCo model, in model order."""
    names = []
    for i in range(int(model.ncam)):
        name = model.camera(i).name
        if name:
            names.append(str(name))
    return tuple(names)


class ExtraCameras:
    """Renders a simulated robot's cameras that its observations do not carry.

    Args:
        model, data: the robot's MuJoCo model and data (read, never written).
        every: render every N-th call of ``frames`` (1 = each one).
        size: (height, width) of the rendered frames.
        cameras: which cameras to consider (default: every named camera of the model).
    """

    def __init__(
        self,
        model: Any,
        data: Any,
        every: int = 10,
        size: tuple[int, int] = (120, 160),
        cameras: tuple[str, ...] | None = None,
    ) -> None:
        self.model = model
        self.data = data
        self.every = max(1, int(every))
        self.size = (int(size[0]), int(size[1]))
        self.cameras = tuple(cameras) if cameras is not None else model_cameras(model)
        self.rendered = 0
        self._renderer: Any = None
        self._broken = False

    def frames(self, tick: int, present: set[str]) -> dict[str, NDArray[np.uint8]]:
        """Frames of the cameras not in ``present``, on every ``every``-th tick (else none)."""
        missing = [c for c in self.cameras if c not in present]
        if not missing or self._broken or tick % self.every != 0:
            return {}
        try:
            if self._renderer is None:
                from hardware.sim.render import CameraRenderer

                self._renderer = CameraRenderer(self.model, *self.size)
            images: dict[str, NDArray[np.uint8]] = self._renderer.render(self.data, missing)
        except Exception:  # no GL, a closed context: the recording goes on without these views
            log.warning("cannot render %s for the recording; they stay empty", ", ".join(missing), exc_info=True)
            self._broken = True
            return {}
        self.rendered += len(images)
        return images

    def close(self) -> None:
        if self._renderer is not None:
            try:
                self._renderer.close()
            except Exception:
                log.debug("renderer close failed", exc_info=True)
            self._renderer = None
