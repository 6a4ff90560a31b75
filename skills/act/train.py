"""The ACT training loop, the ``act`` family's trainer (``skills.families``): AdamW, an optional
warm-up and cosine decay (the paper's schedule is constant), L1 on normalised action chunks plus
``kl_weight`` times the CVAE's KL term, periodic checkpoints with exact resume, a progress bar and
the loss curve. One process (CPU or one GPU); the same seed, data and step count give the same
weights, and a run resumed from a checkpoint continues exactly as if it had not stopped.

Output directory (a loadable skill once ``write_skill_json`` ran)::

    model.safetensors, checkpoint.json     weights + config + stats (skills.act.checkpoint)
    train_state.safetensors, train_state.json   optimiser moments, RNG states, loss curve (resume)
    loss.csv, loss.png                     the loss curve (total, L1, KL)
"""

from __future__ import annotations

import csv
import logging
import math
import os
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from skills.act.checkpoint import load_checkpoint, save_checkpoint
from skills.act.config import ACTConfig
from skills.act.model import ACTModel, kl_divergence, parameter_count
from skills.data import WindowDataset
from skills.normalize import MinMaxNormalizer
from skills.pvedp.train import lr_lambda, pick_device, random_shift, to_tensors
from skills.train_progress import log_checkpoint
from skills.train_state import read_train_state_meta, restore_train_state, save_train_state

log = logging.getLogger(__name__)

TRAIN_STATE_FORMAT = "act-train-state"
TRAIN_STATE_VERSION = 1

Curve = list[tuple[int, float]]


@dataclass
class TrainResult:
    out_dir: Path
    steps: int
    final_loss: float
    first_loss: float
    seconds: float
    losses: Curve


def schedule(warmup: int, total: int, cosine: bool) -> Callable[[int], float]:
    """Learning-rate factor: linear warm-up to 1, then constant or (``cosine``) cosine decay to 0."""
    if cosine:
        f: Callable[[int], float] = lr_lambda(warmup, total)
        return f
    return lambda step: min(1.0, (step + 1) / max(1, warmup))


class ACTLoss(nn.Module):
    """One training forward: (L1 of the predicted normalised chunk, KL of the posterior)."""

    def __init__(self, model: ACTModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, state: Tensor, images: Tensor, action: Tensor, eps: Tensor) -> tuple[Tensor, Tensor]:
        pred, mu, logvar = self.model(state, images, action, eps)
        assert mu is not None and logvar is not None
        return nn.functional.l1_loss(pred, action), kl_divergence(mu, logvar)


@dataclass
class _Curves:
    total: Curve
    l1: Curve
    kl: Curve


def _save_train_state(
    out: Path,
    step: int,
    model: nn.Module,
    optim: torch.optim.Optimizer,
    rng: np.random.Generator,
    noise_gen: torch.Generator,
    curves: _Curves,
    fingerprint: str,
    config: ACTConfig,
) -> None:
    meta = {
        "format": TRAIN_STATE_FORMAT,
        "format_version": TRAIN_STATE_VERSION,
        "step": step,
        "losses": curves.total,
        "l1": curves.l1,
        "kl": curves.kl,
        "data_fingerprint": fingerprint,
        "config": config.model_dump(mode="json"),
    }
    save_train_state(out, model, optim, rng, noise_gen, meta)


def _load_train_state(
    out: Path,
    model: nn.Module,
    optim: torch.optim.Optimizer,
    rng: np.random.Generator,
    noise_gen: torch.Generator,
    fingerprint: str,
    config: ACTConfig,
) -> tuple[int, _Curves]:
    """The step and loss curves of the run in ``out``, its state restored into the given objects."""
    meta = read_train_state_meta(out, fingerprint)
    if meta.get("format") != TRAIN_STATE_FORMAT or meta.get("format_version") != TRAIN_STATE_VERSION:
        raise ValueError(
            f"{out / 'train_state.json'}: a {meta.get('format')!r} v{meta.get('format_version')} train state, "
            f"not {TRAIN_STATE_FORMAT} v{TRAIN_STATE_VERSION} (was it trained with another --policy?)"
        )
    if ACTConfig.model_validate(meta["config"]).model_dump(exclude={"train"}) != config.model_dump(exclude={"train"}):
        raise ValueError(f"--resume: the model config differs from the run in {out}; use the same --config")
    step = restore_train_state(out, meta, model, optim, rng, noise_gen)

    def curve(key: str) -> Curve:
        return [(int(s), float(v)) for s, v in meta.get(key, [])]

    return step, _Curves(curve("losses"), curve("l1"), curve("kl"))


def write_loss_curve(out: Path, curves: _Curves) -> None:
    """loss.csv (step, loss, l1, kl) and loss.png (log scale; matplotlib's Agg backend)."""
    l1, kl = dict(curves.l1), dict(curves.kl)
    with (out / "loss.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "loss", "l1", "kl"])
        w.writerows((s, v, l1.get(s, ""), kl.get(s, "")) for s, v in curves.total)
    if not curves.total:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, c in (("total", curves.total), ("L1 (normalised)", curves.l1), ("KL", curves.kl)):
        ax.plot([s for s, _ in c], [max(v, 1e-8) for _, v in c], label=name)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "loss.png", dpi=100)
    plt.close(fig)


def train(
    config: ACTConfig,
    dataset: WindowDataset,
    out_dir: str | Path,
    *,
    steps: int | None = None,
    seed: int = 0,
    resume: bool = False,
    device: str | None = None,
    fingerprint: str = "",
    progress: bool = True,
    extra: dict[str, Any] | None = None,
    init: str | Path | None = None,
) -> TrainResult:
    """Train an ACT model on ``dataset`` (windows of one observation and ``chunk_size`` actions)
    and write checkpoints into ``out_dir``. ``init`` starts from a trained ACT skill's weights and
    normalisation (fine-tuning); its model config must match ``config``."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise ValueError("ACT trains in one process (one CPU or GPU); run it without torchrun")
    if dataset.n_obs_steps != config.n_obs_steps or dataset.horizon != config.chunk_size:
        raise ValueError(
            f"the dataset has windows of {dataset.n_obs_steps} observations and {dataset.horizon} actions; "
            f"ACT needs {config.n_obs_steps} and chunk_size {config.chunk_size}"
        )
    dev = pick_device(device)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tc = config.train
    total = int(steps if steps is not None else tc.steps)

    init_ckpt = None
    if init is not None:
        init_ckpt = load_checkpoint(Path(init))
        if init_ckpt.config.model_dump(exclude={"train"}) != config.model_dump(exclude={"train"}):
            raise ValueError(f"--init {init}: its model config differs from this run's; use the same --config")
    normalizer = init_ckpt.normalizer if init_ckpt is not None else MinMaxNormalizer.fit(dataset.fit_stats())
    dataset.set_normalizer(normalizer)

    torch.manual_seed(seed)
    model = ACTModel(config).to(dev)
    if init_ckpt is not None:
        model.load_state_dict(init_ckpt.model.state_dict())
    log.info("ACT %s: %d parameters, %d image tokens", config.name, parameter_count(model), model.image_pos.shape[1])
    optim = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay, foreach=True)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, schedule(tc.warmup_steps, total, tc.cosine))
    rng = np.random.default_rng(seed)
    noise_gen = torch.Generator(device=dev)
    noise_gen.manual_seed(seed)
    start = 0
    curves = _Curves([], [], [])
    if resume:
        start, curves = _load_train_state(out, model, optim, rng, noise_gen, fingerprint, config)
        with warnings.catch_warnings():  # fast-forwarding the schedule before any optimiser step is intended
            warnings.simplefilter("ignore", UserWarning)
            for _ in range(start):
                sched.step()
        log.info("resumed from step %d in %s", start, out)
    net = ACTLoss(model)
    bf16 = tc.precision == "bf16"
    if bf16:
        model.to(memory_format=torch.channels_last)

    def save(step: int) -> None:
        save_checkpoint(
            out, model, config, normalizer, fingerprint, extra={"step": step, "seed": seed, **(extra or {})}
        )
        _save_train_state(out, step, model, optim, rng, noise_gen, curves, fingerprint, config)
        write_loss_curve(out, curves)
        if curves.total:
            log_checkpoint(out, step, total, curves.total[-1][1], start, t0)

    from tqdm import tqdm

    bar = tqdm(total=total, initial=start, disable=not progress, desc="train act", unit="step")
    t0 = time.perf_counter()
    run_l1: list[float] = []
    run_kl: list[float] = []
    model.train()
    for step in range(start, total):
        idx = rng.integers(0, len(dataset), size=tc.batch_size)
        state, images, action = to_tensors(dataset.batch(idx), dev)
        images = random_shift(images[:, 0], tc.shift_px, noise_gen)
        eps = torch.randn((action.shape[0], config.transformer.latent_dim), generator=noise_gen, device=dev)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=bf16):
            l1, kl = net(state[:, 0], images, action, eps)
        loss = l1.float() + tc.kl_weight * kl.float()
        optim.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        optim.step()
        sched.step()
        run_l1.append(float(l1.detach()))
        run_kl.append(float(kl.detach()))
        if (step + 1) % tc.log_every == 0 or step + 1 == total:
            m_l1, m_kl = float(np.mean(run_l1)), float(np.mean(run_kl))
            run_l1.clear()
            run_kl.clear()
            curves.total.append((step + 1, m_l1 + tc.kl_weight * m_kl))
            curves.l1.append((step + 1, m_l1))
            curves.kl.append((step + 1, m_kl))
            bar.set_postfix({"l1": f"{m_l1:.4f}", "kl": f"{m_kl:.4f}", "lr": f"{sched.get_last_lr()[0]:.1e}"})
        bar.update(1)
        if (step + 1) % tc.checkpoint_every == 0 and step + 1 < total:
            save(step + 1)
    bar.close()
    save(total)
    seconds = time.perf_counter() - t0
    first = curves.total[0][1] if curves.total else math.nan
    final = curves.total[-1][1] if curves.total else math.nan
    log.info("trained %d steps in %.0f s; loss %.4f -> %.4f", total - start, seconds, first, final)
    return TrainResult(out, total, final, first, seconds, curves.total)
