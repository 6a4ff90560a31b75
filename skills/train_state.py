"""A training run's resumable state on disk, for every policy family's trainer.

``train_state.safetensors`` holds the model's tensors (``model.<name>``), the optimiser's per-
parameter state (``optim.<index>.<key>``) and the torch random states; ``train_state.json`` holds
the step, the numpy generator's state, the data fingerprint, the config and whatever the trainer
adds (loss curves, EMA counters). Both are written atomically, so a run killed at any moment
resumes from its last complete checkpoint, exactly: ``--resume`` then repeats the uninterrupted
run's losses and weights.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from hardware.atomic_file import atomic_path, write_json_atomic
from skills.checkpoint_io import state_tensors

TENSORS_FILE = "train_state.safetensors"
META_FILE = "train_state.json"


def save_train_state(
    out: Path,
    model: nn.Module,
    optim: torch.optim.Optimizer,
    rng: np.random.Generator,
    noise_gen: torch.Generator,
    meta: dict[str, Any],
) -> None:
    """Write the tensors and ``meta`` (plus the numpy generator's state as ``rng``) into ``out``."""
    tensors = {f"model.{k}": v for k, v in state_tensors(model).items()}
    tensors["noise_rng"] = noise_gen.get_state().contiguous()
    tensors["torch_rng"] = torch.get_rng_state().contiguous()
    device = next(model.parameters()).device
    if device.type == "cuda":
        tensors["cuda_rng"] = torch.cuda.get_rng_state(device).contiguous()
    for i, p in enumerate(model.parameters()):
        for key, val in optim.state.get(p, {}).items():
            if isinstance(val, torch.Tensor):
                tensors[f"optim.{i}.{key}"] = (
                    val.detach().cpu().reshape(-1).clone() if val.dim() == 0 else val.detach().cpu().contiguous()
                )
    with atomic_path(out / TENSORS_FILE) as tmp:
        save_file(tensors, str(tmp))
    write_json_atomic(out / META_FILE, {**meta, "rng": rng.bit_generator.state})


def read_train_state_meta(out: Path, fingerprint: str) -> dict[str, Any]:
    """The run's JSON; a missing run or other data raise with what to do."""
    path = out / META_FILE
    if not path.is_file():
        raise FileNotFoundError(f"--resume: {path} does not exist (no earlier run in {out})")
    meta: dict[str, Any] = json.loads(path.read_text())
    if meta.get("data_fingerprint") != fingerprint:
        raise ValueError(f"--resume: the data differ from the run in {out} (fingerprint mismatch); use a new --out")
    return meta


def restore_train_state(
    out: Path,
    meta: dict[str, Any],
    model: nn.Module,
    optim: torch.optim.Optimizer,
    rng: np.random.Generator,
    noise_gen: torch.Generator,
) -> int:
    """Load the saved tensors into ``model``, ``optim`` and the random generators; the step reached."""
    tensors = load_file(str(out / TENSORS_FILE))
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")})
    noise_gen.set_state(tensors["noise_rng"])
    torch.set_rng_state(tensors["torch_rng"])
    device = next(model.parameters()).device
    if device.type == "cuda" and "cuda_rng" in tensors:
        torch.cuda.set_rng_state(tensors["cuda_rng"], device)
    rng.bit_generator.state = meta["rng"]
    params = list(model.parameters())
    state: dict[int, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, idx, key = k.split(".", 2)
            state.setdefault(int(idx), {})[key] = v
    for i, st in state.items():
        optim.state[params[i]] = {
            key: (val.reshape(()) if key == "step" else val.to(device)) for key, val in st.items()
        }
    return int(meta["step"])
