"""FE-EMA: frequency-enhanced EMA, the paper's spatio-frequency fusion on visual features.

    (cA, cH, cV, cD) = HaarDWT(X)            at H/2 x W/2
    X_freq  = ResBlock(cA + cH + cV + cD)     brought back to H x W (nearest upsampling)
    X_space = EMA(X)                          at H x W
    alpha   = sigmoid(W . GAP(X))             one scalar per sample, in (0, 1)
    V       = alpha * X_space + (1 - alpha) * X_freq

The ResBlock is depthwise (3x3 per channel) so the module stays nearly free in parameters, as
in the paper's cost table. Odd-sized maps are padded by edge replication before the DWT and
the upsampled branch is cropped back. Note that with orthonormal Haar filters the plain sum
cA + cH + cV + cD equals twice the top-left pixel of each 2x2 block; the paper's formula is
kept as written and the ResBlock learns on top of it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from skills.pvedp.ema import EMA
from skills.pvedp.wavelet import HaarDWT


def _groups(channels: int, group_size: int) -> int:
    return max(1, channels // group_size)


class DepthwiseResBlock(nn.Module):
    """x + GN(DW3x3(Mish(GN(DW3x3(x))))), then Mish."""

    def __init__(self, channels: int, group_size: int = 16) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
            nn.GroupNorm(_groups(channels, group_size), channels),
            nn.Mish(),
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels),
            nn.GroupNorm(_groups(channels, group_size), channels),
        )
        self.act = nn.Mish()

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.act(x + self.body(x))
        return out


class FEEMA(nn.Module):
    """Fuses an EMA spatial branch and a Haar frequency branch with a learned gate alpha."""

    def __init__(self, channels: int, groups: int = 32, gn_group_size: int = 16) -> None:
        super().__init__()
        self.dwt = HaarDWT()
        self.freq = DepthwiseResBlock(channels, gn_group_size)
        self.space = EMA(channels, groups)
        self.gate = nn.Linear(channels, 1)
        nn.init.zeros_(self.gate.weight)
        nn.init.zeros_(self.gate.bias)  # alpha starts at 0.5: both branches equally weighted
        self.last_alpha: Tensor | None = None
        """The most recent alpha, (B,), for inspection and tests (detached)."""

    def alpha(self, x: Tensor) -> Tensor:
        """alpha = sigmoid(W . GAP(X)), shape (B, 1, 1, 1)."""
        return torch.sigmoid(self.gate(x.mean(dim=(2, 3)))).view(-1, 1, 1, 1)

    def forward(self, x: Tensor) -> Tensor:
        h, w = x.shape[-2:]
        padded = F.pad(x, (0, w % 2, 0, h % 2), mode="replicate") if (h % 2 or w % 2) else x
        ca, ch, cv, cd = self.dwt(padded)
        x_freq = self.freq(ca + ch + cv + cd)
        x_freq = F.interpolate(x_freq, scale_factor=2.0, mode="nearest")[..., :h, :w]
        x_space = self.space(x)
        a = self.alpha(x)
        self.last_alpha = a.detach().view(-1)
        return a * x_space + (1.0 - a) * x_freq
