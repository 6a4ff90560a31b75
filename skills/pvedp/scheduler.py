"""DDPM noise schedule for training and a DDIM sampler, written here (no ``diffusers`` dependency).

Squared-cosine ("cap v2") betas over ``num_train_timesteps`` steps, epsilon prediction,
predicted clean samples clipped to [-range, range]. DDIM (eta = 0, deterministic given the
initial noise) visits ``num_inference_steps`` evenly spaced steps ("leading" spacing, as in
Diffusion Policy's setup: 90, 80, ..., 0 for 100 / 10); the final step uses alpha_bar = 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor

from skills.pvedp.config import DiffusionConfig


def squared_cosine_betas(num_steps: int, max_beta: float = 0.999) -> Tensor:
    """beta_i = 1 - alpha_bar((i+1)/T) / alpha_bar(i/T), alpha_bar(s) = cos^2((s + 0.008) / 1.008 * pi / 2)."""

    def alpha_bar(s: float) -> float:
        return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta) for i in range(num_steps)]
    return torch.tensor(betas, dtype=torch.float64, device="cpu")


class DiffusionSchedule:
    """The forward (noising) process and the DDIM reverse process for one config."""

    def __init__(self, cfg: DiffusionConfig) -> None:
        self.cfg = cfg
        self.betas = squared_cosine_betas(cfg.num_train_timesteps)
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        self.set_inference_steps(cfg.num_inference_steps)

    @property
    def num_train_timesteps(self) -> int:
        return self.cfg.num_train_timesteps

    def set_inference_steps(self, n: int) -> None:
        """Choose the DDIM step count; precomputes every per-step coefficient as Python floats."""
        total = self.cfg.num_train_timesteps
        if not 1 <= n <= total:
            raise ValueError(f"DDIM steps must be in [1, {total}], got {n}")
        ratio = total // n
        self.timesteps = [i * ratio for i in range(n)][::-1]
        ac = self.alphas_cumprod.tolist()
        self._coeffs: list[tuple[int, float, float, float, float]] = []
        for t in self.timesteps:
            a_t = ac[t]
            a_prev = ac[t - ratio] if t - ratio >= 0 else 1.0
            self._coeffs.append((t, math.sqrt(a_t), math.sqrt(1 - a_t), math.sqrt(a_prev), math.sqrt(1 - a_prev)))

    def add_noise(self, x0: Tensor, noise: Tensor, t: Tensor) -> Tensor:
        """q(x_t | x_0) = sqrt(a_bar_t) x_0 + sqrt(1 - a_bar_t) noise, t: (B,) long."""
        ac = self.alphas_cumprod.to(device=x0.device, dtype=x0.dtype)[t]
        shape = (-1,) + (1,) * (x0.dim() - 1)
        return ac.sqrt().view(shape) * x0 + (1 - ac).sqrt().view(shape) * noise

    @property
    def steps(self) -> list[tuple[int, tuple[float, float, float, float]]]:
        """The DDIM steps in order: (timestep, (sqrt a_t, sqrt(1 - a_t), sqrt a_prev, sqrt(1 - a_prev)))."""
        return [(t, tuple(c)) for t, *c in self._coeffs]  # type: ignore[misc]

    def update(self, x: Tensor, eps: Tensor, coeffs: Tensor | tuple[float, float, float, float]) -> Tensor:
        """One DDIM step x_t -> x_prev from the predicted epsilon: the one formula the eager loop
        and the compiled engines' step graphs share."""
        sa, s1a, sap, s1ap = coeffs[0], coeffs[1], coeffs[2], coeffs[3]
        x0 = (x - s1a * eps) / sa
        if self.cfg.clip_sample:
            x0 = x0.clamp(-self.cfg.clip_sample_range, self.cfg.clip_sample_range)
        return sap * x0 + s1ap * eps

    def sample(self, denoise: Callable[[Tensor, Tensor], Tensor], noise: Tensor) -> Tensor:
        """Run DDIM from ``noise``; ``denoise(x_t, t_batch)`` returns the predicted epsilon."""
        x = noise
        b = x.shape[0]
        for t, coeffs in self.steps:
            tt = torch.full((b,), t, dtype=torch.long, device=x.device)
            x = self.update(x, denoise(x, tt), coeffs)
        return x
