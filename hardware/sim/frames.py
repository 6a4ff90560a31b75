"""Camera images rendered when first read: a simulated observation renders only what someone uses.

A chunked policy reads its cameras once per chunk (PVE-DP: the step its next chunk starts
from), the scripted expert of an evaluation's prefix and the ground-truth checkers never: with
``SimRobot(lazy_images=True)`` an observation's ``images`` is a ``LazyFrames`` mapping that
knows which cameras it has (``in``, ``keys``, ``len`` cost nothing) and renders one the first
time it is read, from the simulation state the observation was taken in. That state lasts until
the robot's next ``act`` or ``reset``; reading a camera not rendered by then is a
``StaleFrameError`` (the frame it would show is gone), never a frame of a later state. A
camera renders on the thread that took the observation (the renderer's GL context is bound to
it): reading an unrendered camera from another thread is a ``RuntimeError``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Mapping

import numpy as np
from numpy.typing import NDArray

Frame = NDArray[np.uint8]


class StaleFrameError(RuntimeError):
    """A lazily rendered camera was read after the robot moved on from the state it shows."""


class LazyFrames(Mapping[str, Frame]):
    """The cameras of one observation, each rendered on first read (see the module docstring).

    ``render(camera)`` renders from the robot's current state; ``current()`` says whether that is
    still the state this observation was taken in."""

    __slots__ = ("_cameras", "_current", "_frames", "_render", "_thread")

    def __init__(self, cameras: tuple[str, ...], render: Callable[[str], Frame], current: Callable[[], bool]) -> None:
        self._cameras = cameras
        self._render = render
        self._current = current
        self._frames: dict[str, Frame] = {}
        self._thread = threading.get_ident()

    def __getitem__(self, camera: str) -> Frame:
        frame = self._frames.get(camera)
        if frame is not None:
            return frame
        if camera not in self._cameras:
            raise KeyError(camera)
        if threading.get_ident() != self._thread:
            raise RuntimeError(
                f"camera {camera!r} read first from another thread than the one that observed: "
                "read an observation's images on the control thread (the renderer is bound to it)"
            )
        if not self._current():
            raise StaleFrameError(
                f"camera {camera!r} of this observation was read after the robot acted or reset: read an "
                "observation's images before the next act() (or build the SimRobot with lazy_images=False)"
            )
        frame = self._frames[camera] = self._render(camera)
        return frame

    def __contains__(self, camera: object) -> bool:
        return camera in self._cameras

    def __iter__(self) -> Iterator[str]:
        return iter(self._cameras)

    def __len__(self) -> int:
        return len(self._cameras)

    @property
    def rendered(self) -> tuple[str, ...]:
        """The cameras read (and so rendered) so far."""
        return tuple(self._frames)

    def __repr__(self) -> str:
        return f"LazyFrames({list(self._cameras)}, rendered={list(self._frames)})"
