"""Fixed sinusoidal position embeddings: 1-D for token sequences, 2-D for image feature maps.

The 2-D form (DETR's, which ACT uses) gives half of the channels to the row and half to the
column, each a sin/cos pair per frequency, so attention can tell where on the image a token is.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def sinusoid_1d(length: int, dim: int) -> Tensor:
    """(length, dim): position p in channel 2k is sin(p / 10000^(2k/dim)), in 2k+1 its cosine."""
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    out = torch.zeros(length, dim)
    out[:, 0::2] = torch.sin(pos * freq)
    out[:, 1::2] = torch.cos(pos * freq[: dim // 2])
    return out


def sinusoid_2d(height: int, width: int, dim: int) -> Tensor:
    """(height * width, dim) in row-major token order: ``dim // 2`` channels encode the row
    (normalised to [0, 2 pi]), the other half the column."""
    half = dim // 2
    scale = 2 * math.pi
    ys = (torch.arange(height, dtype=torch.float32) + 1) / height * scale
    xs = (torch.arange(width, dtype=torch.float32) + 1) / width * scale
    freq = 10000.0 ** (2 * (torch.arange(half // 2, dtype=torch.float32)) / half)

    def encode(v: Tensor) -> Tensor:
        a = v[:, None] / freq  # (n, half/2)
        return torch.stack([a.sin(), a.cos()], dim=-1).flatten(1)  # (n, half), sin/cos interleaved

    row = encode(ys)[:, None, :].expand(height, width, half)
    col = encode(xs)[None, :, :].expand(height, width, half)
    return torch.cat([row, col], dim=-1).reshape(height * width, dim)
