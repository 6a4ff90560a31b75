"""Cameras: the latest-frame thread, colour order and size, and a camera that disappears and comes back."""

from __future__ import annotations

import time

import numpy as np
import pytest

from hardware.real.cameras import CameraError, OpenCVCamera
from hardware.real.emulators.camera import FakeCameraSource


def wait_for(cond, timeout: float = 3.0) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def test_latest_frame_is_rgb_resized_and_fresh() -> None:
    src = FakeCameraSource(shape=(120, 160), fps=100)
    cam = OpenCVCamera(0, name="cam_high", shape=(60, 80), capture_factory=src.open)
    cam.connect()
    try:
        frame, t = cam.latest(max_age_s=0.5)
        assert frame.shape == (60, 80, 3) and frame.dtype == np.uint8
        assert frame[0, 0, 1] == 200 and frame[-1, -1, 1] == 0  # bright quadrant stays top-left
        n1 = int(cam.latest()[0][0, 0, 2])  # frame number (blue in BGR -> index 2 in RGB)
        time.sleep(0.1)
        frame2, t2 = cam.latest()
        assert t2 > t and int(frame2[0, 0, 2]) != n1  # it keeps the newest, not a queue
    finally:
        cam.disconnect()


def test_camera_that_disappears_and_comes_back() -> None:
    src = FakeCameraSource(shape=(48, 64), fps=100)
    cam = OpenCVCamera("/dev/video7", name="cam_left_wrist", shape=(48, 64), reconnect_s=0.05, capture_factory=src.open)
    cam.connect()
    try:
        src.available = False  # unplugged
        time.sleep(0.3)
        with pytest.raises(CameraError, match="old"):
            cam.latest(max_age_s=0.1)
        src.available = True  # plugged back in
        assert wait_for(lambda: time.monotonic() - cam.latest_time() < 0.05)
        assert cam.reconnects >= 1 and src.opens >= 2
        cam.latest(max_age_s=0.1)
    finally:
        cam.disconnect()


def test_camera_that_cannot_open_names_its_source() -> None:
    src = FakeCameraSource()
    src.available = False
    with pytest.raises(CameraError, match="/dev/video9"):
        OpenCVCamera("/dev/video9", capture_factory=src.open).connect()
