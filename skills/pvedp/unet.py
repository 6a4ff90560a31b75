"""FiLM-conditioned 1-D U-Net over an action chunk (Diffusion Policy's denoiser).

Residual blocks of Conv1d + GroupNorm + Mish; each block's hidden features are scaled and
shifted (FiLM) by a linear map of the condition = sinusoidal diffusion-step embedding
concatenated with the observation features. Input and output: (B, horizon, action_dim).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from skills.pvedp.config import UNetConfig


class SinusoidalEmbedding(nn.Module):
    """Transformer-style sin/cos embedding of a (B,) step index -> (B, dim)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / max(half - 1, 1))
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: Tensor) -> Tensor:
        args = t.float()[:, None] * self.freqs[None, :]  # type: ignore[index]
        return torch.cat([args.sin(), args.cos()], dim=-1)


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, cin: int, cout: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(cin, cout, kernel, padding=kernel // 2), nn.GroupNorm(groups, cout), nn.Mish()
        )

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.net(x)
        return out


class FiLMResBlock(nn.Module):
    """Two ConvBlocks, FiLM (scale, shift) from the condition between them, and a residual path."""

    def __init__(self, cin: int, cout: int, cond_dim: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.block1 = ConvBlock(cin, cout, kernel, groups)
        self.block2 = ConvBlock(cout, cout, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * cout))
        self.skip: nn.Module = nn.Conv1d(cin, cout, 1) if cin != cout else nn.Identity()
        self.cout = cout

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        h = self.block1(x)
        scale, shift = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block2(h * (1.0 + scale) + shift)
        out: Tensor = h + self.skip(x)
        return out


class Level(nn.Module):
    """One U-Net resolution: two FiLM residual blocks, then a resampling layer."""

    def __init__(self, res1: FiLMResBlock, res2: FiLMResBlock, resample: nn.Module) -> None:
        super().__init__()
        self.res1 = res1
        self.res2 = res2
        self.resample = resample

    def forward(self, x: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        """Returns (features before resampling, resampled features)."""
        h = self.res2(self.res1(x, cond), cond)
        return h, self.resample(h)


class ConditionalUNet1D(nn.Module):
    """Predicts the noise of a noisy action chunk given the diffusion step and observation features."""

    def __init__(self, action_dim: int, global_cond_dim: int, cfg: UNetConfig) -> None:
        super().__init__()
        e = cfg.step_embed_dim
        self.step_embed = nn.Sequential(SinusoidalEmbedding(e), nn.Linear(e, 4 * e), nn.Mish(), nn.Linear(4 * e, e))
        cond_dim = e + global_cond_dim
        k, g = cfg.kernel_size, cfg.n_groups
        dims = [action_dim, *cfg.down_dims]
        pairs = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (cin, cout) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(
                Level(
                    FiLMResBlock(cin, cout, cond_dim, k, g),
                    FiLMResBlock(cout, cout, cond_dim, k, g),
                    nn.Conv1d(cout, cout, 3, stride=2, padding=1) if not last else nn.Identity(),
                )
            )
        mid = cfg.down_dims[-1]
        self.mid = nn.ModuleList([FiLMResBlock(mid, mid, cond_dim, k, g), FiLMResBlock(mid, mid, cond_dim, k, g)])
        self.up = nn.ModuleList()
        for cin, cout in reversed(pairs[1:]):
            self.up.append(
                Level(
                    FiLMResBlock(2 * cout, cin, cond_dim, k, g),
                    FiLMResBlock(cin, cin, cond_dim, k, g),
                    nn.ConvTranspose1d(cin, cin, 4, stride=2, padding=1),
                )
            )
        d0 = cfg.down_dims[0]
        self.final = nn.Sequential(ConvBlock(d0, d0, k, g), nn.Conv1d(d0, action_dim, 1))

    def forward(self, sample: Tensor, timestep: Tensor, global_cond: Tensor) -> Tensor:
        x = sample.transpose(1, 2)  # (B, A, T)
        cond = torch.cat([self.step_embed(timestep), global_cond], dim=-1)
        skips = []
        for level in self.down:
            h, x = level(x, cond)
            skips.append(h)
        for res in self.mid:
            x = res(x, cond)
        for level in self.up:
            _, x = level(torch.cat([x, skips.pop()], dim=1), cond)
        out: Tensor = self.final(x).transpose(1, 2)
        return out
