"""The real robot's configuration file (YAML), validated with pydantic.

See ``examples/real_robot.yaml`` for a complete, commented example. Every device is named by the
port / channel / source it lives on, so that a wrong entry can be reported by that name.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

CONFIG_VERSION = 1


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ArmConfig(_Strict):
    port: str
    """The U2D2 serial device of this arm (e.g. /dev/ttyDXL_puppet_left)."""
    baudrate: int = 1_000_000
    latency_ms: float = Field(default=16.0, gt=0)


class BaseConfig(_Strict):
    channel: str = "can0"
    interface: str = "socketcan"
    max_linear: float = Field(default=0.5, gt=0, le=1.8)
    max_angular: float = Field(default=1.0, gt=0, le=1.0)
    track: float = Field(default=0.5, gt=0)
    connect_timeout_s: float = Field(default=1.0, gt=0)


class ImuConfig(_Strict):
    kind: Literal["wt901", "bno055"] = "wt901"
    port: str
    baudrate: int = 115200


class CameraConfig(_Strict):
    source: int | str
    """A device index (0) or path (/dev/video0) or stream URL, as cv2.VideoCapture takes it."""
    fps: float = 30.0


class CockpitConfig(_Strict):
    """The teleoperation cockpit: two leader arms and two pedal IMUs."""

    leaders: dict[Literal["left", "right"], ArmConfig]
    pedals: dict[Literal["left", "right"], ImuConfig]


class RealRobotConfig(_Strict):
    version: int = CONFIG_VERSION
    arms: dict[Literal["left", "right"], ArmConfig]
    max_step_deg: float = Field(default=5.0, gt=0, le=30)
    """Largest change of a follower joint target per control step."""
    base: BaseConfig | None = None
    ee_imus: dict[Literal["left", "right"], ImuConfig] = Field(default_factory=dict)
    cameras: dict[str, CameraConfig] = Field(default_factory=dict)
    image_shape: tuple[int, int] = (480, 640)
    camera_max_age_s: float = Field(default=0.2, gt=0)
    cockpit: CockpitConfig | None = None


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message says which entry and why."""


def load_config(path: str | os.PathLike[str]) -> RealRobotConfig:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"robot config {p} does not exist (see examples/real_robot.yaml)")
    try:
        raw = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"robot config {p} is not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise ConfigError(f"robot config {p} must be a mapping at the top level")
    try:
        cfg = RealRobotConfig.model_validate(raw)
    except ValidationError as exc:
        raise ConfigError(f"robot config {p} is invalid:\n{exc}") from exc
    if cfg.version > CONFIG_VERSION:
        raise ConfigError(f"robot config {p} has version {cfg.version}; this library reads up to {CONFIG_VERSION}")
    missing = {"left", "right"} - set(cfg.arms)
    if missing:
        raise ConfigError(f"robot config {p}: arms must name both 'left' and 'right' (missing {sorted(missing)})")
    return cfg
