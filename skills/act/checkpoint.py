"""ACT checkpoints: safetensors weights + one JSON (config, normalisation stats, data fingerprint,
format version, weights hash). Loading never unpickles anything.

Directory layout::

    model.safetensors     the network's tensors
    checkpoint.json       {"format": "act-checkpoint", "format_version": 1, "config": {...},
                           "stats": {"state": {"min", "max"}, "action": {...}},
                           "data_fingerprint": "...", "weights_sha256": "...", "extra": {...}}
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError

from skills.act.config import ACTConfig
from skills.act.model import ACTModel
from skills.checkpoint_io import (
    META_FILE,
    checkpoint_fields,
    load_weights,
    read_checkpoint_meta,
    read_normalizer,
    write_checkpoint,
)
from skills.normalize import MinMaxNormalizer

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "act-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, of another format version, or does not fit its config."""


@dataclass
class LoadedCheckpoint:
    model: ACTModel
    config: ACTConfig
    normalizer: MinMaxNormalizer
    data_fingerprint: str
    extra: dict[str, Any] = field(default_factory=dict)


def save_checkpoint(
    directory: str | Path,
    model: torch.nn.Module,
    config: ACTConfig,
    normalizer: MinMaxNormalizer,
    data_fingerprint: str = "",
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model.safetensors`` and ``checkpoint.json`` into ``directory`` (each atomically)."""
    fields = checkpoint_fields(config, normalizer, data_fingerprint, extra)
    return write_checkpoint(directory, model, fields, CHECKPOINT_FORMAT, CHECKPOINT_VERSION)


def read_meta(directory: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON, validated for format and version."""
    return read_checkpoint_meta(directory, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "ACT", CheckpointError)


def load_checkpoint(directory: str | Path, device: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Rebuild the model from the stored config and load its verified weights (strictly)."""
    d = Path(directory)
    meta = read_meta(d)
    try:
        config = ACTConfig.model_validate(meta["config"])
    except ValidationError as exc:
        raise CheckpointError(f"{d / META_FILE}: the stored config is not a valid ACTConfig: {exc}") from exc
    normalizer = read_normalizer(d, meta, config.state_dim, config.action_dim, CheckpointError)
    model = ACTModel(config)
    load_weights(d, meta, model, f"preset {config.name!r}", CheckpointError)
    model.to(device).eval()
    return LoadedCheckpoint(
        model, config, normalizer, str(meta.get("data_fingerprint", "")), dict(meta.get("extra", {}))
    )
