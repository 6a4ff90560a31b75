"""Offscreen rendering of the model's cameras, one ``mujoco.Renderer`` per image size.

Creating a renderer costs 0.1-0.3 s, so it is made once per size and reused. Shadows and
multisampling dominate the software-rendering cost on CPU (FACTS.md: ~15 FPS with them, ~97
without at 480x640), so both are off: the model sets ``offsamples=0`` and ``shadowsize=0``,
and the scene flag for shadows is cleared here.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)


def ensure_gl_backend() -> None:
    """Default to EGL offscreen rendering when no backend was chosen (headless machines)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


class CameraRenderer:
    """Renders named cameras of one model at one size; created once, reused every step."""

    def __init__(self, model: object, height: int, width: int) -> None:
        ensure_gl_backend()
        import mujoco

        self._mujoco = mujoco
        self.model = model
        self.height = int(height)
        self.width = int(width)
        self.renderer = mujoco.Renderer(model, height=self.height, width=self.width)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self.renders = 0

    def render(self, data: object, cameras: Iterable[str]) -> dict[str, NDArray[np.uint8]]:
        """One RGB image (H x W x 3, uint8) per camera name, only for the cameras asked for."""
        out: dict[str, NDArray[np.uint8]] = {}
        for name in cameras:
            self.renderer.update_scene(data, camera=name)
            self.renderer.scene.flags[self._mujoco.mjtRndFlag.mjRND_SHADOW] = False
            out[name] = self.renderer.render().copy()
            self.renders += 1
        return out

    def close(self) -> None:
        self.renderer.close()
