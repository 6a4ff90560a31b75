"""Offscreen rendering of the model's cameras, one ``mujoco.Renderer`` per image size.

Creating a renderer costs 0.1-0.3 s, so it is made once per size and reused. Shadows and
multisampling dominate the cost of software rendering (FACTS.md: ~15 FPS with them, ~97
without at 480x640), so both are off: the model sets ``offsamples=0`` and ``shadowsize=0``,
and the scene flags for shadows, reflections, the skybox and haze are cleared here (skybox and
haze cost another ~30% on llvmpipe and add nothing a policy needs).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)


def _load_triton_before_gl() -> None:
    """Load Triton (if installed) before the first GL context exists.

    Triton's native library crashes the process (SIGSEGV) when it is first loaded after an EGL
    context was created, and torchvision loads it on import through ``torch._dynamo``; the
    CUDA builds of torch install it even on CPU machines. Loading it first (~0.1 s) makes the
    order in which a program renders and imports a learned policy irrelevant.
    """
    import importlib.util
    import sys

    if "triton" in sys.modules or importlib.util.find_spec("triton") is None:
        return
    try:
        import triton  # noqa: F401
    except Exception:  # a broken triton must not stop rendering; torch then treats it as absent
        log.debug("triton failed to import before the GL context", exc_info=True)


def ensure_gl_backend() -> None:
    """Default to EGL offscreen rendering when no backend was chosen (headless machines)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


class CameraRenderer:
    """Renders named cameras of one model at one size; created once, reused every step."""

    def __init__(self, model: object, height: int, width: int) -> None:
        ensure_gl_backend()
        _load_triton_before_gl()
        import mujoco

        self._mujoco = mujoco
        self.model = model
        self.height = int(height)
        self.width = int(width)
        self.renderer = mujoco.Renderer(model, height=self.height, width=self.width)
        self._off = [
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
            mujoco.mjtRndFlag.mjRND_HAZE,
        ]
        self.renders = 0

    def render(self, data: object, cameras: Iterable[str]) -> dict[str, NDArray[np.uint8]]:
        """One RGB image (H x W x 3, uint8) per camera name, only for the cameras asked for."""
        out: dict[str, NDArray[np.uint8]] = {}
        for name in cameras:
            self.renderer.update_scene(data, camera=name)
            for flag in self._off:
                self.renderer.scene.flags[flag] = False
            out[name] = self.renderer.render().copy()
            self.renders += 1
        return out

    def close(self) -> None:
        self.renderer.close()
