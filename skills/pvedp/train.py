"""The PVE-DP training loop, the ``pvedp`` family's trainer (``skills.families``): AdamW, warm-up +
cosine learning rate, an EMA of the weights, periodic checkpoints with resume, a fixed seed, a
progress bar and the loss curve.

Device-agnostic: it picks CUDA when present, and under ``torchrun`` (WORLD_SIZE > 1) it joins
the process group, wraps the model in DistributedDataParallel and draws a different batch
stream per rank; only rank 0 writes files. The same seed, data and step count give the same
weights (on one CPU process; GPU kernels may differ in the last bits).

Output directory (a loadable skill once ``write_skill_json`` ran)::

    model.safetensors, checkpoint.json     EMA weights + config + stats (skills.pvedp.checkpoint)
    train_state.safetensors, train_state.json   raw weights, optimiser moments, RNG states (resume)
    loss.csv, loss.png                     the loss curve
"""

from __future__ import annotations

import copy
import csv
import logging
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from skills.data import WindowDataset
from skills.normalize import MinMaxNormalizer
from skills.pvedp.checkpoint import save_checkpoint
from skills.pvedp.config import PVEDPConfig
from skills.pvedp.model import PVEDPModel, images_to_tensor
from skills.train_progress import log_checkpoint
from skills.train_state import read_train_state_meta, restore_train_state, save_train_state

log = logging.getLogger(__name__)

TRAIN_STATE_VERSION = 1


@dataclass
class TrainResult:
    out_dir: Path
    steps: int
    final_loss: float
    first_loss: float
    seconds: float
    losses: list[tuple[int, float]]


def lr_lambda(warmup: int, total: int) -> Any:
    """Linear warm-up to 1, then cosine decay to 0 at ``total``."""

    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / max(1, warmup)
        progress = (step - warmup) / max(1, total - warmup)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    return f


class WeightEMA:
    """Exponential moving average of a model's weights, decay warming up as (1 + n) / (10 + n)."""

    def __init__(self, model: nn.Module, max_decay: float) -> None:
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.max_decay = max_decay
        self.updates = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        d = min(self.max_decay, (1 + self.updates) / (10 + self.updates))
        ema_params: list[torch.Tensor] = list(self.model.parameters())
        params = [p.detach() for p in model.parameters()]
        torch._foreach_lerp_(ema_params, params, 1.0 - d)  # one fused update instead of a Python loop
        for eb, b in zip(self.model.buffers(), model.buffers()):
            eb.copy_(b)


class DenoisingLoss(nn.Module):
    """The whole training forward (encode, noise, denoise, MSE) in one call, so DDP can wrap it.

    Returns (denoising MSE, auxiliary object-position MSE); the second is 0 without ``aux``."""

    def __init__(self, model: PVEDPModel) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        state: torch.Tensor,
        images: torch.Tensor,
        action: torch.Tensor,
        noise: torch.Tensor,
        t: torch.Tensor,
        aux: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        feats = self.model.frame_features(images)
        cond = self.model.global_cond(state, feats)
        noisy = self.model.schedule.add_noise(action, noise, t)
        denoise = torch.nn.functional.mse_loss(self.model(noisy, t, cond), noise)
        if aux is None:
            return denoise, torch.zeros((), device=denoise.device)
        return denoise, torch.nn.functional.mse_loss(self.model.aux_predict(feats), aux)


def _dist_info() -> tuple[int, int, int]:
    """(rank, world_size, local_rank) from torchrun's environment (0, 1, 0 when absent)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def pick_device(device: str | None, local_rank: int = 0) -> torch.device:
    if device:
        return torch.device(device)
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def aux_tensor(batch: dict[str, np.ndarray], device: torch.device) -> torch.Tensor | None:
    """The batch's normalised auxiliary targets (B, aux_dim), or None when it has none."""
    if "aux" not in batch:
        return None
    return torch.from_numpy(np.ascontiguousarray(batch["aux"], dtype=np.float32)).to(device)


def to_tensors(batch: dict[str, np.ndarray], device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A numpy window batch -> (state, images as float (B, n_obs, n_cams, 3, H, W), action) on ``device``."""
    state = torch.from_numpy(np.ascontiguousarray(batch["state"], dtype=np.float32)).to(device)
    images = images_to_tensor(torch.from_numpy(batch["images"]).to(device))
    action = torch.from_numpy(np.ascontiguousarray(batch["action"], dtype=np.float32)).to(device)
    return state, images, action


def random_shift(images: torch.Tensor, pad: int, generator: torch.Generator) -> torch.Tensor:
    """Random-shift augmentation of (..., C, H, W) images: edge-pad by ``pad`` and crop back at a
    per-image random offset (every camera and step of a window gets its own)."""
    if pad <= 0:
        return images
    *lead, c, h, w = images.shape
    flat = images.reshape(-1, c, h, w)
    n = flat.shape[0]
    padded = torch.nn.functional.pad(flat, (pad, pad, pad, pad), mode="replicate")
    off = torch.randint(0, 2 * pad + 1, (2, n), generator=generator, device=images.device)
    rows = (off[0][:, None] + torch.arange(h, device=images.device))[:, None, :, None]
    cols = (off[1][:, None] + torch.arange(w, device=images.device))[:, None, None, :]
    idx_n = torch.arange(n, device=images.device)[:, None, None, None]
    idx_c = torch.arange(c, device=images.device)[None, :, None, None]
    return padded[idx_n, idx_c, rows, cols].reshape(*lead, c, h, w)


def _save_train_state(
    out: Path,
    step: int,
    model: nn.Module,
    ema: WeightEMA,
    optim: torch.optim.Optimizer,
    rng: np.random.Generator,
    noise_gen: torch.Generator,
    losses: list[tuple[int, float]],
    fingerprint: str,
    config: PVEDPConfig,
    aux_losses: list[tuple[int, float]] | None = None,
) -> None:
    meta = {
        "format": "pvedp-train-state",
        "format_version": TRAIN_STATE_VERSION,
        "step": step,
        "ema_updates": ema.updates,
        "losses": losses,
        "aux_losses": aux_losses or [],
        "data_fingerprint": fingerprint,
        "config": config.model_dump(mode="json"),
    }
    save_train_state(out, model, optim, rng, noise_gen, meta)


def _load_train_state(
    out: Path,
    model: nn.Module,
    ema: WeightEMA,
    optim: torch.optim.Optimizer,
    rng: np.random.Generator,
    noise_gen: torch.Generator,
    fingerprint: str,
    config: PVEDPConfig,
) -> tuple[int, list[tuple[int, float]], list[tuple[int, float]]]:
    """The step, the loss curve and the auxiliary loss curve of the run in ``out``, restored into the given objects."""
    meta = read_train_state_meta(out, fingerprint)
    if meta.get("format_version") != TRAIN_STATE_VERSION:
        raise ValueError(
            f"{out / 'train_state.json'}: train-state version {meta.get('format_version')} is not {TRAIN_STATE_VERSION}"
        )
    if PVEDPConfig.model_validate(meta["config"]).model_dump(exclude={"train"}) != config.model_dump(exclude={"train"}):
        raise ValueError(f"--resume: the model config differs from the run in {out}; use the same --config")
    step = restore_train_state(out, meta, model, optim, rng, noise_gen)
    from skills.pvedp.checkpoint import load_checkpoint

    ema.model.load_state_dict(load_checkpoint(out).model.state_dict())
    ema.updates = int(meta["ema_updates"])
    losses = [(int(s), float(v)) for s, v in meta["losses"]]
    aux = [(int(s), float(v)) for s, v in meta.get("aux_losses", [])]
    return step, losses, aux


def write_loss_curve(
    out: Path, losses: list[tuple[int, float]], aux_losses: list[tuple[int, float]] | None = None
) -> None:
    """loss.csv (step, loss[, aux]) and loss.png (log-scale plot, matplotlib Agg); ``aux`` is the
    auxiliary object-position MSE, logged at the same steps when the config has one."""
    aux_at = dict(aux_losses or [])
    with (out / "loss.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "loss", "aux"] if aux_at else ["step", "loss"])
        w.writerows([(s, v, aux_at.get(s, "")) for s, v in losses] if aux_at else losses)
    if not losses:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([s for s, _ in losses], [v for _, v in losses], label="denoising MSE")
    if aux_at:
        ax.plot(list(aux_at), list(aux_at.values()), label="object-position MSE (auxiliary)")
        ax.legend()
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("MSE (normalised)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "loss.png", dpi=100)
    plt.close(fig)


def train(
    config: PVEDPConfig,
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
    """Train a PVE-DP model on ``dataset`` and write checkpoints into ``out_dir``.

    ``init`` starts from a trained skill's weights and keeps its normalisation (fine-tuning,
    e.g. after a data aggregation round); its model config must match ``config``."""
    rank, world, local_rank = _dist_info()
    distributed = world > 1
    dev = pick_device(device, local_rank)
    if distributed and not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    out = Path(out_dir)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    tc = config.train
    total = int(steps if steps is not None else tc.steps)

    init_ckpt = None
    if init is not None:
        from skills.pvedp.checkpoint import load_checkpoint

        init_ckpt = load_checkpoint(Path(init))
        if init_ckpt.model.cfg.model_dump(exclude={"train"}) != config.model_dump(exclude={"train"}):
            raise ValueError(f"--init {init}: its model config differs from this run's; use the same --config")
    normalizer = init_ckpt.normalizer if init_ckpt is not None else MinMaxNormalizer.fit(dataset.fit_stats())
    dataset.set_normalizer(normalizer)

    torch.manual_seed(seed)
    model = PVEDPModel(config).to(dev)
    if init_ckpt is not None:
        model.load_state_dict(init_ckpt.model.state_dict())
    ema = WeightEMA(model, tc.ema_decay)
    optim = torch.optim.AdamW(model.parameters(), lr=tc.lr, betas=tc.betas, weight_decay=tc.weight_decay, foreach=True)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lr_lambda(tc.warmup_steps, total))
    rng = np.random.default_rng(seed + 1000 * rank)
    noise_gen = torch.Generator(device=dev)
    noise_gen.manual_seed(seed + 1000 * rank)
    start = 0
    losses: list[tuple[int, float]] = []
    aux_losses: list[tuple[int, float]] = []
    if resume:
        start, losses, aux_losses = _load_train_state(out, model, ema, optim, rng, noise_gen, fingerprint, config)
        with warnings.catch_warnings():  # fast-forwarding the schedule before any optimiser step is intended
            warnings.simplefilter("ignore", UserWarning)
            for _ in range(start):
                sched.step()
        log.info("resumed from step %d in %s", start, out)
    net: nn.Module = DenoisingLoss(model)
    if distributed:
        net = torch.nn.parallel.DistributedDataParallel(net, device_ids=[dev.index] if dev.type == "cuda" else None)

    bf16 = tc.precision == "bf16"
    if bf16:
        model.to(memory_format=torch.channels_last)
    if config.aux_dim and not getattr(dataset, "has_aux", False):
        raise ValueError(
            f"the config asks for auxiliary targets {list(config.aux_objects)} but the dataset has none: "
            "load the segments with aux_objects (simulated episodes recorded with object poses)"
        )
    running_aux: list[float] = []

    def loss_of(batch: dict[str, np.ndarray]) -> torch.Tensor:
        state, images, action = to_tensors(batch, dev)
        aux = aux_tensor(batch, dev) if config.aux_dim else None
        images = random_shift(images, tc.shift_px, noise_gen)
        noise = torch.randn(action.shape, generator=noise_gen, device=dev)
        t = torch.randint(0, model.schedule.num_train_timesteps, (action.shape[0],), generator=noise_gen, device=dev)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=bf16):
            denoise, aux_loss = net(state, images, action, noise, t, aux)
        running.append(float(denoise.detach()))
        if aux is None:
            return denoise.float()
        running_aux.append(float(aux_loss.detach()))
        return denoise.float() + tc.aux_weight * aux_loss.float()

    from tqdm import tqdm

    bar = tqdm(total=total, initial=start, disable=not progress or rank != 0, desc="train", unit="step")
    t0 = time.perf_counter()
    running: list[float] = []
    model.train()
    first_loss = losses[0][1] if losses else float("nan")

    def save(step: int) -> None:
        if rank != 0:
            return
        save_checkpoint(
            out, ema.model, config, normalizer, fingerprint, extra={"step": step, "seed": seed, **(extra or {})}
        )
        _save_train_state(out, step, model, ema, optim, rng, noise_gen, losses, fingerprint, config, aux_losses)
        write_loss_curve(out, losses, aux_losses)
        if losses:
            log_checkpoint(out, step, total, losses[-1][1], start, t0)

    for step in range(start, total):
        idx = rng.integers(0, len(dataset), size=tc.batch_size)
        loss = loss_of(dataset.batch(idx))
        optim.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        optim.step()
        sched.step()
        ema.update(model)
        if (step + 1) % tc.log_every == 0 or step + 1 == total:
            mean = float(np.mean(running))
            running.clear()
            losses.append((step + 1, mean))
            if math.isnan(first_loss):
                first_loss = mean
            post = {"loss": f"{mean:.4f}", "lr": f"{sched.get_last_lr()[0]:.2e}"}
            if running_aux:
                aux_mean = float(np.mean(running_aux))
                running_aux.clear()
                aux_losses.append((step + 1, aux_mean))
                post["aux"] = f"{aux_mean:.4f}"
            bar.set_postfix(post)
        bar.update(1)
        if (step + 1) % tc.checkpoint_every == 0 and step + 1 < total:
            save(step + 1)
    bar.close()
    save(total)
    seconds = time.perf_counter() - t0
    final = losses[-1][1] if losses else float("nan")
    log.info("trained %d steps in %.0f s; loss %.4f -> %.4f", total - start, seconds, first_loss, final)
    return TrainResult(out, total, final, first_loss, seconds, losses)
