"""Checkpoint files every policy family shares: ``model.safetensors`` (the tensors) and
``checkpoint.json`` (format, version, config, normalisation stats, the weights' hash), each
written atomically and read back with errors that name what is wrong. Never pickle.

A family's ``checkpoint.py`` says its format name and version, rebuilds its model from the
config and calls these.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from hardware.atomic_file import atomic_path, write_json_atomic
from skills.normalize import MinMaxNormalizer

WEIGHTS_FILE = "model.safetensors"
META_FILE = "checkpoint.json"


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def state_tensors(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """Contiguous CPU copies of a module's persistent state (what safetensors stores)."""
    return {k: v.detach().to("cpu").contiguous() for k, v in module.state_dict().items()}


def checkpoint_fields(
    config: Any, normalizer: MinMaxNormalizer, data_fingerprint: str = "", extra: dict[str, Any] | None = None
) -> dict[str, Any]:
    """What a policy checkpoint's JSON holds beside its format: the config (a pydantic model), the
    normalisation stats, the data fingerprint and any extra entries."""
    return {
        "config": config.model_dump(mode="json"),
        "stats": normalizer.to_json(),
        "data_fingerprint": data_fingerprint,
        "extra": extra or {},
    }


def write_checkpoint(
    directory: str | Path,
    model: torch.nn.Module,
    fields: dict[str, Any],
    fmt: str,
    version: int,
) -> Path:
    """Write ``model.safetensors`` and ``checkpoint.json`` (``fields`` plus format, version and the
    weights' hash) into ``directory``, each atomically: the one writer every policy family's
    checkpoints go through."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    weights = d / WEIGHTS_FILE
    with atomic_path(weights) as tmp:
        save_file(state_tensors(model), str(tmp), metadata={"format": fmt, "version": str(version)})
    meta = {"format": fmt, "format_version": version, **fields, "weights_sha256": sha256_file(weights)}
    write_json_atomic(d / META_FILE, meta)
    return d


def read_checkpoint_meta(
    directory: str | Path,
    fmt: str,
    version: int,
    family: str,
    error: type[ValueError] = ValueError,
) -> dict[str, Any]:
    """A checkpoint's JSON, validated for format, version and its config and stats entries; a
    problem raises ``error`` (the family's checkpoint error) naming what is wrong."""
    path = Path(directory) / META_FILE
    if not path.is_file():
        raise error(f"{path} does not exist: {directory} is not a {family} checkpoint directory")
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{path} is not valid JSON ({exc}); the checkpoint is corrupt") from exc
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise error(f"{path} is not a {fmt} file (format={found!r})")
    if meta.get("format_version") != version:
        raise error(
            f"{path} has format_version {meta.get('format_version')!r}; this code reads version {version}. "
            "Retrain or convert the checkpoint."
        )
    for key in ("config", "stats"):
        if key not in meta:
            raise error(f"{path} lacks its {key!r} entry; the checkpoint is incomplete")
    return meta


def read_normalizer(
    directory: Path, meta: dict[str, Any], state_dim: int, action_dim: int, error: type[ValueError] = ValueError
) -> MinMaxNormalizer:
    """The checkpoint's normalisation stats, checked against the model's state and action sizes."""
    try:
        normalizer = MinMaxNormalizer(meta["stats"])
        dims = (normalizer.dim("state"), normalizer.dim("action"))
    except (KeyError, TypeError) as exc:
        raise error(f"{directory / META_FILE}: malformed normalisation stats ({exc})") from exc
    if dims != (state_dim, action_dim):
        raise error(
            f"{directory}: normalisation stats are for state {dims[0]} / action {dims[1]} dims, "
            f"the config expects {state_dim} / {action_dim}"
        )
    return normalizer


def load_weights(
    directory: Path, meta: dict[str, Any], model: torch.nn.Module, described: str, error: type[ValueError] = ValueError
) -> None:
    """Load ``model.safetensors`` into ``model`` strictly, after checking its hash against the JSON;
    a mismatch names the tensors that do not fit (``described`` says which config they were built from)."""
    weights = directory / WEIGHTS_FILE
    if not weights.is_file():
        raise error(f"{weights} is missing")
    expected_hash = meta.get("weights_sha256")
    if expected_hash and sha256_file(weights) != expected_hash:
        raise error(f"{weights} does not match the hash in {META_FILE}: the weights are corrupt or were replaced")
    try:
        tensors = load_file(str(weights), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise error(f"{weights} is not a readable safetensors file ({exc}); the checkpoint is corrupt") from exc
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
        raise error(f"{weights} does not fit the config in {META_FILE} ({described}): tensors " + "; ".join(parts))
    model.load_state_dict(tensors, strict=True)
