"""EMA: Efficient Multi-scale Attention with cross-spatial learning (Ouyang et al., 2023).

Channels are split into ``groups`` sub-features. In each group a 1x1 branch pools along H and
along W separately (directional pooling), passes both through one shared 1x1 convolution and
gates the group with their sigmoids, then GroupNorm; a parallel 3x3 branch sees a wider
neighbourhood. Each branch's global descriptor, softmax-normalised over channels, weights the
other branch's pixels (cross-spatial learning); the summed map gates the input. The output
has the input's shape.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class EMA(nn.Module):
    """Efficient Multi-scale Attention over a (B, C, H, W) map; ``groups`` must divide C."""

    def __init__(self, channels: int, groups: int = 32) -> None:
        super().__init__()
        if groups < 1 or channels % groups:
            raise ValueError(f"EMA group factor {groups} must divide the channel count {channels}")
        self.groups = groups
        cg = channels // groups
        self.conv1x1 = nn.Conv2d(cg, cg, kernel_size=1)
        self.conv3x3 = nn.Conv2d(cg, cg, kernel_size=3, padding=1)
        self.norm = nn.GroupNorm(cg, cg)

    def forward(self, x: Tensor) -> Tensor:
        b, c, h, w = x.shape
        g = self.groups
        cg = c // g
        gx = x.reshape(b * g, cg, h, w)
        # Directional pooling: average over W (-> per-row) and over H (-> per-column).
        pooled_h = gx.mean(dim=3, keepdim=True)  # (bg, cg, h, 1)
        pooled_w = gx.mean(dim=2, keepdim=True).transpose(2, 3)  # (bg, cg, w, 1)
        hw = self.conv1x1(torch.cat([pooled_h, pooled_w], dim=2))
        gate_h, gate_w = torch.split(hw, [h, w], dim=2)
        branch1 = self.norm(gx * gate_h.sigmoid() * gate_w.transpose(2, 3).sigmoid())
        branch2 = self.conv3x3(gx)
        # Cross-spatial learning: one branch's channel descriptor weights the other's pixels.
        d1 = branch1.mean(dim=(2, 3)).softmax(dim=1).unsqueeze(1)  # (bg, 1, cg)
        d2 = branch2.mean(dim=(2, 3)).softmax(dim=1).unsqueeze(1)
        p1 = branch1.reshape(b * g, cg, h * w)
        p2 = branch2.reshape(b * g, cg, h * w)
        weights = (torch.bmm(d1, p2) + torch.bmm(d2, p1)).reshape(b * g, 1, h, w)
        return (gx * weights.sigmoid()).reshape(b, c, h, w)
