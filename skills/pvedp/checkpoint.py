"""PVE-DP checkpoints: safetensors weights + one JSON (config, normalisation stats, data
fingerprint, format version, weights hash). Loading never unpickles anything.

Directory layout::

    model.safetensors     the network's tensors (the EMA weights after training)
    checkpoint.json       {"format": "pvedp-checkpoint", "format_version": 1, "config": {...},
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
from safetensors.torch import load_file, save_file

from hardware.atomic_file import atomic_path, write_json_atomic
from skills import checkpoint_io
from skills.checkpoint_io import META_FILE, WEIGHTS_FILE, sha256_file
from skills.normalize import MinMaxNormalizer
from skills.pvedp.config import PVEDPConfig
from skills.pvedp.model import PVEDPModel

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "pvedp-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, of another format version, or does not fit its config."""


@dataclass
class LoadedCheckpoint:
    model: PVEDPModel
    config: PVEDPConfig
    normalizer: MinMaxNormalizer
    data_fingerprint: str
    extra: dict[str, Any] = field(default_factory=dict)


def save_checkpoint(
    directory: str | Path,
    model: torch.nn.Module,
    config: PVEDPConfig,
    normalizer: MinMaxNormalizer,
    data_fingerprint: str = "",
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model.safetensors`` and ``checkpoint.json`` into ``directory`` (atomically each)."""
    fields = checkpoint_io.checkpoint_fields(config, normalizer, data_fingerprint, extra)
    return checkpoint_io.write_checkpoint(directory, model, fields, CHECKPOINT_FORMAT, CHECKPOINT_VERSION)


def read_meta(directory: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON, validated for format and version."""
    return checkpoint_io.read_checkpoint_meta(
        directory, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, "PVE-DP", CheckpointError
    )


def load_checkpoint(directory: str | Path, device: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Rebuild the model from the config, then load and verify its weights (strict: every tensor
    must exist with the right shape)."""
    d = Path(directory)
    meta = read_meta(d)
    try:
        config = PVEDPConfig.model_validate(meta["config"])
    except ValidationError as exc:
        raise CheckpointError(f"{d / META_FILE}: the stored config is not a valid PVEDPConfig: {exc}") from exc
    normalizer = checkpoint_io.read_normalizer(d, meta, config.state_dim, config.action_dim, CheckpointError)
    model = PVEDPModel(config)
    described = f"preset {config.name!r}, fe_ema={config.fe_ema}, quat={config.quat}"
    checkpoint_io.load_weights(d, meta, model, described, CheckpointError)
    model.to(device).eval()
    return LoadedCheckpoint(
        model, config, normalizer, str(meta.get("data_fingerprint", "")), dict(meta.get("extra", {}))
    )


def convert_weights(directory: str | Path, dtype: str = "float16") -> Path:
    """Rewrite a checkpoint's floating-point tensors as ``float16`` / ``bfloat16`` / ``float32``
    (halves the file for committing or shipping; loading casts back to the model's float32).
    The JSON's hash and ``extra.weights_dtype`` are updated."""
    d = Path(directory)
    meta = read_meta(d)
    target = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32}.get(dtype)
    if target is None:
        raise ValueError(f"dtype must be float16, bfloat16 or float32, got {dtype!r}")
    weights = d / WEIGHTS_FILE
    tensors = load_file(str(weights))
    out = {k: (v.to(target) if v.is_floating_point() else v).contiguous() for k, v in tensors.items()}
    with atomic_path(weights) as tmp:
        save_file(out, str(tmp), metadata={"format": CHECKPOINT_FORMAT, "version": str(CHECKPOINT_VERSION)})
    meta["weights_sha256"] = sha256_file(weights)
    meta.setdefault("extra", {})["weights_dtype"] = dtype
    write_json_atomic(d / META_FILE, meta)
    return d
