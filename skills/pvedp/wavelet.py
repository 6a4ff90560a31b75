"""Single-level 2-D Haar wavelet transform with fixed (non-learned) orthonormal filters.

``dwt`` splits a (B, C, H, W) map with even H, W into four (B, C, H/2, W/2) sub-bands:
cA (low-pass both ways), cH (horizontal edges: top minus bottom rows), cV (vertical edges:
left minus right columns), cD (diagonal). The filters are orthonormal, so ``idwt`` (the
transposed convolution with the same filters) reconstructs the input exactly up to rounding.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def haar_filters(dtype: torch.dtype = torch.float32) -> Tensor:
    """The four 2x2 Haar analysis filters stacked as (4, 1, 2, 2): A, H, V, D."""
    a = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    h = torch.tensor([[1.0, 1.0], [-1.0, -1.0]])
    v = torch.tensor([[1.0, -1.0], [1.0, -1.0]])
    d = torch.tensor([[1.0, -1.0], [-1.0, 1.0]])
    return (torch.stack([a, h, v, d]) * 0.5).unsqueeze(1).to(dtype)


class HaarDWT(nn.Module):
    """Forward transform; the filters are a buffer (saved, moved with the module, never trained)."""

    filters: Tensor

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("filters", haar_filters(), persistent=False)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        b, c, h, w = x.shape
        if h % 2 or w % 2:
            raise ValueError(f"Haar DWT needs even height and width, got {h}x{w} (pad the map first)")
        weight = self.filters.to(x.dtype).repeat(c, 1, 1, 1)  # (4C, 1, 2, 2), group c holds A,H,V,D of channel c
        y = F.conv2d(x, weight, stride=2, groups=c).view(b, c, 4, h // 2, w // 2)
        return y[:, :, 0], y[:, :, 1], y[:, :, 2], y[:, :, 3]


class HaarIDWT(nn.Module):
    """Inverse transform: (cA, cH, cV, cD) -> the (B, C, 2h, 2w) map."""

    filters: Tensor

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("filters", haar_filters(), persistent=False)

    def forward(self, ca: Tensor, ch: Tensor, cv: Tensor, cd: Tensor) -> Tensor:
        b, c, h, w = ca.shape
        y = torch.stack([ca, ch, cv, cd], dim=2).view(b, 4 * c, h, w)
        weight = self.filters.to(ca.dtype).repeat(c, 1, 1, 1)
        return F.conv_transpose2d(y, weight, stride=2, groups=c)


def dwt(x: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Functional form of ``HaarDWT``."""
    return HaarDWT().to(x.device)(x)


def idwt(ca: Tensor, ch: Tensor, cv: Tensor, cd: Tensor) -> Tensor:
    """Functional form of ``HaarIDWT``."""
    return HaarIDWT().to(ca.device)(ca, ch, cv, cd)
