"""A film strip of a run: one camera frame at the start and at the end of every subtask, labelled.

It is a Robot decorator (it keeps the latest frame it sees) plus a transition listener (it takes
that frame when a skill finishes), so it adds nothing to the control loop but a reference copy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hardware.interface import Observation, Robot, RobotWrapper


class FilmStrip(RobotWrapper):
    """Wraps a robot; ``on_transition`` is the listener; ``save(path)`` writes the PNG strip."""

    def __init__(self, robot: Robot, camera: str = "cam_high", max_frames: int = 12) -> None:
        super().__init__(robot)
        self.camera = camera
        self.max_frames = max_frames
        self.frames: list[tuple[str, NDArray[np.uint8]]] = []
        self._latest: NDArray[np.uint8] | None = None

    def observe(self) -> Observation:
        obs = self.robot.observe()
        img = obs.images.get(self.camera)
        if img is not None:
            self._latest = img
            if not self.frames:
                self.frames.append(("start", img.copy()))
        return obs

    def on_transition(self, event: Any) -> None:
        skill = getattr(event, "skill", None)
        status = str(getattr(event, "to_status", ""))
        done = skill and status in ("SUCCESS", "FAILURE")
        if done and self._latest is not None and len(self.frames) < self.max_frames:
            self.frames.append((f"{skill}: {status}", self._latest.copy()))

    def image(self) -> NDArray[np.uint8]:
        """The strip as one RGB image (frames side by side, each with its label)."""
        import cv2

        if not self.frames:
            raise ValueError(f"no {self.camera} frames were observed; was the camera rendered?")
        tiles = []
        for label, frame in self.frames:
            tile = np.ascontiguousarray(frame.copy())
            cv2.rectangle(tile, (0, 0), (tile.shape[1], 22), (0, 0, 0), -1)
            cv2.putText(tile, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        return np.concatenate(tiles, axis=1)

    def save(self, path: str | Path) -> Path:
        import cv2

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), cv2.cvtColor(self.image(), cv2.COLOR_RGB2BGR)):
            raise OSError(f"could not write {path}")
        return path
