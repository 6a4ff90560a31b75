"""PVE-DP checkpoints: safetensors weights + one JSON (config, normalisation stats, data
fingerprint, format version, weights hash). Loading never unpickles anything.

Directory layout::

    model.safetensors     the network's tensors (the EMA weights after training)
    checkpoint.json       {"format": "pvedp-checkpoint", "format_version": 1, "config": {...},
                           "stats": {"state": {"min", "max"}, "action": {...}},
                           "data_fingerprint": "...", "weights_sha256": "...", "extra": {...}}
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from pydantic import ValidationError
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from skills.pvedp.config import PVEDPConfig
from skills.pvedp.model import PVEDPModel
from skills.pvedp.normalize import MinMaxNormalizer

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "pvedp-checkpoint"
CHECKPOINT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
META_FILE = "checkpoint.json"


class CheckpointError(ValueError):
    """A checkpoint that is missing, corrupt, of another format version, or does not fit its config."""


@dataclass
class LoadedCheckpoint:
    model: PVEDPModel
    config: PVEDPConfig
    normalizer: MinMaxNormalizer
    data_fingerprint: str
    extra: dict[str, Any] = field(default_factory=dict)


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def state_tensors(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Contiguous CPU copies of a module's persistent state (what safetensors stores)."""
    return {k: v.detach().to("cpu").contiguous() for k, v in module.state_dict().items()}


def write_checkpoint(
    directory: str | Path,
    model: torch.nn.Module,
    fields: dict[str, Any],
    fmt: str = CHECKPOINT_FORMAT,
    version: int = CHECKPOINT_VERSION,
) -> Path:
    """Write ``model.safetensors`` and ``checkpoint.json`` (``fields`` plus format, version and the
    weights' hash) into ``directory``, each atomically: the one writer every policy family's
    checkpoints go through."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    weights = d / WEIGHTS_FILE
    tmp = weights.with_suffix(".safetensors.tmp")
    save_file(state_tensors(model), str(tmp), metadata={"format": fmt, "version": str(version)})
    tmp.replace(weights)
    meta = {"format": fmt, "format_version": version, **fields, "weights_sha256": sha256_file(weights)}
    meta_tmp = d / (META_FILE + ".tmp")
    meta_tmp.write_text(json.dumps(meta, indent=1))
    meta_tmp.replace(d / META_FILE)
    return d


def save_checkpoint(
    directory: str | Path,
    model: torch.nn.Module,
    config: PVEDPConfig,
    normalizer: MinMaxNormalizer,
    data_fingerprint: str = "",
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model.safetensors`` and ``checkpoint.json`` into ``directory`` (atomically each)."""
    fields = {
        "config": config.model_dump(mode="json"),
        "stats": normalizer.to_json(),
        "data_fingerprint": data_fingerprint,
        "extra": extra or {},
    }
    return write_checkpoint(directory, model, fields)


def read_checkpoint_meta(
    directory: str | Path,
    fmt: str = CHECKPOINT_FORMAT,
    version: int = CHECKPOINT_VERSION,
    family: str = "PVE-DP",
    error: type[ValueError] | None = None,
) -> dict[str, Any]:
    """A checkpoint's JSON, validated for format, version and its config and stats entries; a
    problem raises ``error`` (default ``CheckpointError``) naming what is wrong."""
    err = error or CheckpointError
    path = Path(directory) / META_FILE
    if not path.is_file():
        raise err(f"{path} does not exist: {directory} is not a {family} checkpoint directory")
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise err(f"{path} is not valid JSON ({exc}); the checkpoint is corrupt") from exc
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise err(f"{path} is not a {fmt} file (format={found!r})")
    if meta.get("format_version") != version:
        raise err(
            f"{path} has format_version {meta.get('format_version')!r}; this code reads version {version}. "
            "Retrain or convert the checkpoint."
        )
    for key in ("config", "stats"):
        if key not in meta:
            raise err(f"{path} lacks its {key!r} entry; the checkpoint is incomplete")
    return meta


def read_meta(directory: str | Path) -> dict[str, Any]:
    """The checkpoint's JSON, validated for format and version."""
    return read_checkpoint_meta(directory)


def load_checkpoint(directory: str | Path, device: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Rebuild the model from the config, then load and verify its weights (strict: every tensor
    must exist with the right shape)."""
    d = Path(directory)
    meta = read_meta(d)
    try:
        config = PVEDPConfig.model_validate(meta["config"])
    except ValidationError as exc:
        raise CheckpointError(f"{d / META_FILE}: the stored config is not a valid PVEDPConfig: {exc}") from exc
    normalizer = read_normalizer(d, meta, config.state_dim, config.action_dim)
    model = PVEDPModel(config)
    described = f"preset {config.name!r}, fe_ema={config.fe_ema}, quat={config.quat}"
    load_weights(d, meta, model, described)
    model.to(device).eval()
    return LoadedCheckpoint(
        model, config, normalizer, str(meta.get("data_fingerprint", "")), dict(meta.get("extra", {}))
    )


def read_normalizer(
    directory: Path, meta: dict[str, Any], state_dim: int, action_dim: int, error: type[ValueError] | None = None
) -> MinMaxNormalizer:
    """The checkpoint's normalisation stats, checked against the model's state and action sizes."""
    err = error or CheckpointError
    try:
        normalizer = MinMaxNormalizer(meta["stats"])
        dims = (normalizer.dim("state"), normalizer.dim("action"))
    except (KeyError, TypeError) as exc:
        raise err(f"{directory / META_FILE}: malformed normalisation stats ({exc})") from exc
    if dims != (state_dim, action_dim):
        raise err(
            f"{directory}: normalisation stats are for state {dims[0]} / action {dims[1]} dims, "
            f"the config expects {state_dim} / {action_dim}"
        )
    return normalizer


def load_weights(
    directory: Path, meta: dict[str, Any], model: torch.nn.Module, described: str, error: type[ValueError] | None = None
) -> None:
    """Load ``model.safetensors`` into ``model`` strictly, after checking its hash against the JSON;
    a mismatch names the tensors that do not fit (``described`` says which config they were built from)."""
    err = error or CheckpointError
    weights = directory / WEIGHTS_FILE
    if not weights.is_file():
        raise err(f"{weights} is missing")
    expected_hash = meta.get("weights_sha256")
    if expected_hash and sha256_file(weights) != expected_hash:
        raise err(f"{weights} does not match the hash in {META_FILE}: the weights are corrupt or were replaced")
    try:
        tensors = load_file(str(weights), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise err(f"{weights} is not a readable safetensors file ({exc}); the checkpoint is corrupt") from exc
    expected = model.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    wrong = [k for k in expected if k in tensors and tuple(tensors[k].shape) != tuple(expected[k].shape)]
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. {unexpected[:3]})")
        if wrong:
            k = wrong[0]
            parts.append(
                f"{len(wrong)} of the wrong shape (e.g. {k}: file {tuple(tensors[k].shape)}, "
                f"config {tuple(expected[k].shape)})"
            )
        raise err(f"{weights} does not fit the config in {META_FILE} ({described}): tensors " + "; ".join(parts))
    model.load_state_dict(tensors, strict=True)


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
    tmp = weights.with_suffix(".safetensors.tmp")
    save_file(out, str(tmp), metadata={"format": CHECKPOINT_FORMAT, "version": str(CHECKPOINT_VERSION)})
    tmp.replace(weights)
    meta["weights_sha256"] = sha256_file(weights)
    meta.setdefault("extra", {})["weights_dtype"] = dtype
    (d / META_FILE).write_text(json.dumps(meta, indent=1))
    return d
