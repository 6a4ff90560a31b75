"""A fake camera source for ``OpenCVCamera``: numbered frames, and a switch to unplug it."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray


class FakeCameraSource:
    """A device that delivers BGR frames with its frame number in the first pixel, at ``fps``.

    Set ``available = False`` to unplug it: open captures start failing and new ones do not open,
    until it is set back to True.
    """

    def __init__(self, shape: tuple[int, int] = (480, 640), fps: float = 60.0) -> None:
        self.shape = shape
        self.fps = fps
        self.available = True
        self.count = 0
        self.opens = 0
        self.lock = threading.Lock()

    def frame(self) -> NDArray[np.uint8]:
        with self.lock:
            self.count += 1
            n = self.count
        h, w = self.shape
        img = np.zeros((h, w, 3), dtype=np.uint8)
        img[..., 0] = n % 256  # blue channel in BGR
        img[..., 2] = (n // 256) % 256
        img[: h // 2, : w // 2, 1] = 200  # a bright quadrant, to check orientation and colour order
        return img

    def open(self, _source: Any = None) -> FakeCapture:
        """The capture factory to hand to ``OpenCVCamera(capture_factory=...)``."""
        self.opens += 1
        return FakeCapture(self)


class FakeCapture:
    """The part of ``cv2.VideoCapture`` the camera thread uses."""

    def __init__(self, source: FakeCameraSource) -> None:
        self.source = source
        self.opened = source.available
        self.props: dict[int, float] = {}

    def isOpened(self) -> bool:
        return self.opened and self.source.available

    def set(self, prop: int, value: float) -> bool:
        self.props[prop] = value
        return True

    def read(self) -> tuple[bool, NDArray[np.uint8] | None]:
        time.sleep(1.0 / self.source.fps)
        if not self.isOpened():
            return False, None
        return True, self.source.frame()

    def release(self) -> None:
        self.opened = False
