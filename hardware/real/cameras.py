"""OpenCV cameras, one thread each, always holding the newest frame with its timestamp.

A control loop at 50 Hz must never wait on a camera: each camera's thread reads as fast as the
device delivers, keeps only the latest frame (RGB, resized to the configured shape) and its
monotonic timestamp, and, when the device drops (a USB glitch, a pulled cable), releases it and
reopens it every ``reconnect_s`` until it is back.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

CaptureFactory = Callable[[Any], Any]
"""Opens a capture from a source (device index or path); ``cv2.VideoCapture`` by default."""


class CameraError(RuntimeError):
    """A camera that cannot deliver a (fresh enough) frame."""


class OpenCVCamera:
    """One camera. ``connect()`` starts its thread and waits for the first frame."""

    def __init__(
        self,
        source: int | str,
        name: str = "camera",
        shape: tuple[int, int] = (480, 640),
        fps: float = 30.0,
        reconnect_s: float = 0.5,
        max_failures: int = 3,
        capture_factory: CaptureFactory | None = None,
    ) -> None:
        self.source = source
        self.name = name
        self.shape = shape
        self.fps = fps
        self.reconnect_s = reconnect_s
        self.max_failures = max_failures
        self._factory: CaptureFactory = capture_factory or cv2.VideoCapture
        self._cap: Any = None
        self._frame: NDArray[np.uint8] | None = None
        self._t = -math.inf
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0
        self.reconnects = 0
        self.connected = False

    def _open(self) -> bool:
        try:
            cap = self._factory(self.source)
        except Exception as exc:  # a factory for a missing device may raise
            log.debug("camera %s: open failed: %s", self.name, exc)
            return False
        if cap is None or not cap.isOpened():
            if cap is not None:
                cap.release()
            return False
        h, w = self.shape
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        self._cap = cap
        return True

    def connect(self, timeout_s: float = 3.0) -> None:
        if not self._open():
            raise CameraError(
                f"camera {self.name!r}: cannot open source {self.source!r}; check it is plugged in and that the "
                "config names the right device (e.g. /dev/video0 or 0)"
            )
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"camera {self.name}", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while self.latest_time() == -math.inf:
            if time.monotonic() > deadline:
                self.disconnect()
                raise CameraError(f"camera {self.name!r} ({self.source!r}) opened but sent no frame in {timeout_s} s")
            time.sleep(0.005)
        self.connected = True
        log.info("camera %s connected (%s)", self.name, self.source)

    def _run(self) -> None:
        failures = 0
        while not self._stop.is_set():
            if self._cap is None:
                if self._stop.wait(self.reconnect_s):
                    return
                if self._open():
                    self.reconnects += 1
                    failures = 0
                    log.warning("camera %s is back", self.name)
                continue
            try:
                ok, frame = self._cap.read()
            except Exception:  # a device that vanished mid-read
                ok, frame = False, None
            if not ok or frame is None:
                failures += 1
                if failures >= self.max_failures:
                    log.warning("camera %s dropped; reconnecting every %.1f s", self.name, self.reconnect_s)
                    self._cap.release()
                    self._cap = None
                else:
                    time.sleep(0.002)
                continue
            failures = 0
            self._store(frame)

    def _store(self, frame: Any) -> None:
        h, w = self.shape
        bgr = frame
        if bgr.ndim == 2:
            bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
        if bgr.shape[:2] != (h, w):
            bgr = cv2.resize(bgr, (w, h), interpolation=cv2.INTER_AREA)
        rgb: NDArray[np.uint8] = np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)
        with self._lock:
            self._frame = rgb
            self._t = time.monotonic()
            self.frames += 1

    def latest_time(self) -> float:
        with self._lock:
            return self._t

    def latest(self, max_age_s: float | None = None) -> tuple[NDArray[np.uint8], float]:
        """The newest frame (HxWx3 RGB uint8) and its monotonic time; refuses one older than ``max_age_s``."""
        with self._lock:
            frame, t = self._frame, self._t
        if frame is None:
            raise CameraError(f"camera {self.name!r} has not delivered a frame yet")
        age = time.monotonic() - t
        if max_age_s is not None and age > max_age_s:
            raise CameraError(f"camera {self.name!r}: newest frame is {age:.2f} s old (limit {max_age_s} s)")
        return frame, t

    def disconnect(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self.connected = False
