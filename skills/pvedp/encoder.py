"""Per-camera image encoder: ResNet (GroupNorm, random init) -> FE-EMA -> spatial softmax -> vector.

The full-size trunk is torchvision's ``resnet18`` with every BatchNorm replaced by GroupNorm
(BatchNorm's running statistics misbehave with the EMA of weights and small batches); reduced
trunks for CPU presets are the same BasicBlock architecture with narrower stages. No
pretrained weights are loaded.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor, nn
from torchvision.models import resnet18
from torchvision.models.resnet import BasicBlock, conv1x1

from skills.pvedp.config import EncoderConfig
from skills.pvedp.fe_ema import FEEMA


def group_norm_factory(group_size: int) -> Callable[[int], nn.Module]:
    """A ``norm_layer`` for torchvision ResNets: GroupNorm with channels // group_size groups."""

    def make(channels: int) -> nn.Module:
        return nn.GroupNorm(max(1, channels // group_size), channels)

    return make


def _stage(inplanes: int, planes: int, blocks: int, stride: int, norm: Callable[[int], nn.Module]) -> nn.Sequential:
    downsample = None
    if stride != 1 or inplanes != planes:
        downsample = nn.Sequential(conv1x1(inplanes, planes, stride), norm(planes))
    layers: list[nn.Module] = [BasicBlock(inplanes, planes, stride, downsample, norm_layer=norm)]
    layers += [BasicBlock(planes, planes, norm_layer=norm) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


def resnet_trunk(cfg: EncoderConfig) -> nn.Sequential:
    """The convolutional trunk (no pooling, no classifier) producing a (B, widths[-1], H/32, W/32) map."""
    norm = group_norm_factory(cfg.gn_group_size)
    if cfg.is_torchvision_resnet18:
        net = resnet18(weights=None, norm_layer=norm)
        return nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool, net.layer1, net.layer2, net.layer3, net.layer4)
    stem = nn.Sequential(
        nn.Conv2d(3, cfg.stem_width, kernel_size=7, stride=2, padding=3, bias=False),
        norm(cfg.stem_width),
        nn.ReLU(inplace=True),
        nn.MaxPool2d(kernel_size=3, stride=2, padding=1) if cfg.stem_pool else nn.Identity(),
    )
    stages: list[nn.Module] = []
    inplanes = cfg.stem_width
    for i, (planes, blocks) in enumerate(zip(cfg.widths, cfg.blocks)):
        stages.append(_stage(inplanes, planes, blocks, 1 if i == 0 else 2, norm))
        inplanes = planes
    return nn.Sequential(stem, *stages)


class SpatialSoftmax(nn.Module):
    """Keypoints: a 1x1 conv to K maps, softmax over pixels, expected (x, y) in [-1, 1] -> (B, 2K)."""

    grid: Tensor

    def __init__(self, channels: int, num_keypoints: int, height: int, width: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(channels, num_keypoints, kernel_size=1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, height), torch.linspace(-1, 1, width), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1), persistent=False)
        self.num_keypoints = num_keypoints

    def forward(self, x: Tensor) -> Tensor:
        b = x.shape[0]
        attn = self.proj(x).flatten(2).softmax(dim=-1)  # (B, K, HW)
        return (attn @ self.grid).reshape(b, 2 * self.num_keypoints)


def feature_map_size(image_size: tuple[int, int], stem_pool: bool = True) -> tuple[int, int]:
    """Spatial size of the trunk's last map for an input of ``image_size`` (five stride-2 steps,
    four without the stem's max-pool)."""
    h, w = image_size
    for _ in range(5 if stem_pool else 4):
        h, w = (h + 1) // 2, (w + 1) // 2
    return h, w


class ImageEncoder(nn.Module):
    """uint8-range float images (B, 3, H, W) in [0, 255] -> (B, feature_dim)."""

    def __init__(self, cfg: EncoderConfig, image_size: tuple[int, int], fe_ema: bool) -> None:
        super().__init__()
        self.trunk = resnet_trunk(cfg)
        c = cfg.widths[-1]
        self.fe_ema: nn.Module = FEEMA(c, cfg.ema_groups, cfg.gn_group_size) if fe_ema else nn.Identity()
        fh, fw = feature_map_size(image_size, cfg.stem_pool)
        self.keypoints = SpatialSoftmax(c, cfg.num_keypoints, fh, fw)
        self.out = nn.Sequential(nn.Linear(2 * cfg.num_keypoints, cfg.feature_dim), nn.ReLU())

    def forward(self, images: Tensor) -> Tensor:
        x = images * (2.0 / 255.0) - 1.0
        feat = self.fe_ema(self.trunk(x))
        out: Tensor = self.out(self.keypoints(feat))
        return out
