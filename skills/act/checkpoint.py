"""ACT checkpoints: safetensors weights + one JSON (config, normalisation stats, data fingerprint,
format version, weights hash). Loading never unpickles anything.

Directory layout::

    model.safetensors     the network's tensors
    checkpoint.json       {"format": "act-checkpoint", "format_version": 1, "config": {...},
                           "stats": {"state": {"min", "max"}, "action": {...}},
                           "data_fingerprint": "...", "weights_sha256": "...", "extra": {...}}
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from skills.act.config import ACTConfig
from skills.act.model import ACTModel
from skills.pvedp.checkpoint import sha256_file, state_tensors
from skills.pvedp.normalize import MinMaxNormalizer

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "act-checkpoint"
CHECKPOINT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
META_FILE = "checkpoint.json"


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
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    weights = d / WEIGHTS_FILE
    tmp = weights.with_suffix(".safetensors.tmp")
    save_file(
        state_tensors(model), str(tmp), metadata={"format": CHECKPOINT_FORMAT, "version": str(CHECKPOINT_VERSION)}
    )
    tmp.replace(weights)
    meta = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "config": config.model_dump(mode="json"),
        "stats": normalizer.to_json(),
        "data_fingerprint": data_fingerprint,
        "weights_sha256": sha256_file(weights),
        "extra": extra or {},
    }
    meta_tmp = d / (META_FILE + ".tmp")
    meta_tmp.write_text(json.dumps(meta, indent=1))
    meta_tmp.replace(d / META_FILE)
    return d


def read_meta(directory: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON, validated for format and version."""
    path = Path(directory) / META_FILE
    if not path.is_file():
        raise CheckpointError(f"{path} does not exist: {directory} is not an ACT checkpoint directory")
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path} is not valid JSON ({exc}); the checkpoint is corrupt") from exc
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise CheckpointError(f"{path} is not an {CHECKPOINT_FORMAT} file (format={found!r})")
    if meta.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path} has format_version {meta.get('format_version')!r}; this code reads version {CHECKPOINT_VERSION}"
        )
    for key in ("config", "stats"):
        if key not in meta:
            raise CheckpointError(f"{path} lacks its {key!r} entry; the checkpoint is incomplete")
    return meta


def load_checkpoint(directory: str | Path, device: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Rebuild the model from the stored config and load its verified weights (strictly)."""
    d = Path(directory)
    meta = read_meta(d)
    try:
        config = ACTConfig.model_validate(meta["config"])
    except ValidationError as exc:
        raise CheckpointError(f"{d / META_FILE}: the stored config is not a valid ACTConfig: {exc}") from exc
    try:
        normalizer = MinMaxNormalizer(meta["stats"])
        dims = (normalizer.dim("state"), normalizer.dim("action"))
    except (KeyError, TypeError) as exc:
        raise CheckpointError(f"{d / META_FILE}: malformed normalisation stats ({exc})") from exc
    if dims != (config.state_dim, config.action_dim):
        raise CheckpointError(
            f"{d}: normalisation stats are for state / action dims {dims}, "
            f"the config expects {(config.state_dim, config.action_dim)}"
        )
    weights = d / WEIGHTS_FILE
    if not weights.is_file():
        raise CheckpointError(f"{weights} is missing")
    expected_hash = meta.get("weights_sha256")
    if expected_hash and sha256_file(weights) != expected_hash:
        raise CheckpointError(
            f"{weights} does not match the hash in {META_FILE}: the weights are corrupt or were replaced"
        )
    try:
        tensors = load_file(str(weights), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{weights} is not a readable safetensors file ({exc})") from exc
    model = ACTModel(config)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    wrong = [k for k in expected if k in tensors and tuple(tensors[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or wrong:
        raise CheckpointError(
            f"{weights} does not fit the config in {META_FILE} (preset {config.name!r}): "
            f"missing {missing[:3]}, unexpected {unexpected[:3]}, wrong shape {wrong[:3]}"
        )
    model.load_state_dict(tensors, strict=True)
    model.to(device).eval()
    return LoadedCheckpoint(
        model, config, normalizer, str(meta.get("data_fingerprint", "")), dict(meta.get("extra", {}))
    )
