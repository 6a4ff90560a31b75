"""The ACT family's ``configure``: a preset with the user's overrides (``skills.families``)."""

from __future__ import annotations

from typing import Any

from skills.act.config import ACTConfig, preset

_TRAIN_KEYS = ("batch_size", "precision", "shift_px")
_MODEL_KEYS = ("cameras", "quat", "hidden_state", "robot")


def configure(name: str, overrides: dict[str, Any] | None = None) -> ACTConfig:
    """Preset ``name`` with ``overrides`` applied: ``cameras`` (crops of dropped cameras go too),
    ``quat``, ``hidden_state`` (proprioception indices never seen), ``robot`` (the ``RobotSpec.dims()`` of the robot it is for; RoboMatch by default), and
    the training settings ``batch_size``, ``precision``, ``shift_px``."""
    cfg = preset(name)
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(_TRAIN_KEYS) - set(_MODEL_KEYS))
    if unknown:
        raise ValueError(f"ACT does not take the setting(s) {unknown}; it takes {sorted(_TRAIN_KEYS + _MODEL_KEYS)}")
    update: dict[str, Any] = {k: overrides[k] for k in _MODEL_KEYS if k in overrides}
    if "hidden_state" in update:
        update["hidden_state"] = tuple(int(i) for i in update["hidden_state"])
    if "cameras" in update:
        update["cameras"] = tuple(update["cameras"])
        update["crops"] = {c: v for c, v in cfg.crops.items() if c in update["cameras"]}
    train_update = {k: overrides[k] for k in _TRAIN_KEYS if k in overrides}
    if train_update:
        update["train"] = cfg.train.model_copy(update=train_update).model_dump()
    return ACTConfig.model_validate({**cfg.model_dump(), **update}) if update else cfg
