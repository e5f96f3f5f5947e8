"""Lightweight attention blocks for the P5 slot between the last backbone C2f and SPPF.

The five choices of paper 001 Table 10: none, SE (Hu et al.), ECA (Wang et al.),
coordinate attention (Hou et al.) and CBAM (Woo et al.: channel first, spatial second).
Each block keeps the input shape; ``make_attention(name, channels)`` builds one.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from common.errors import PerceptionError

ATTENTION_CHOICES: tuple[str, ...] = ("none", "se", "eca", "ca", "cbam")


class SE(nn.Module):
    """Squeeze-and-excitation: global average pool, bottleneck MLP, sigmoid channel gate."""

    def __init__(self, c: int, reduction: int = 16) -> None:
        super().__init__()
        hidden = max(8, c // reduction)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Sequential(
            nn.Conv2d(c, hidden, 1, bias=True),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, c, 1, bias=True),
            nn.Sigmoid(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Scale each channel by its learned gate."""
        gate: torch.Tensor = self.fc(self.pool(x))
        return x * gate


class ECA(nn.Module):
    """Efficient channel attention: 1-D conv across pooled channels, adaptive kernel size."""

    def __init__(self, c: int, gamma: int = 2, b: int = 1) -> None:
        super().__init__()
        k = int(abs((math.log2(c) + b) / gamma))
        k = k if k % 2 else k + 1
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.conv = nn.Conv1d(1, 1, k, padding=k // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Gate channels by a local cross-channel interaction of their means."""
        y: torch.Tensor = self.pool(x).squeeze(-1).transpose(1, 2)  # (b, 1, c)
        gate: torch.Tensor = self.conv(y).transpose(1, 2).unsqueeze(-1).sigmoid()
        return x * gate


class CoordAtt(nn.Module):
    """Coordinate attention: direction-aware pooling along H and W, two positional gates."""

    def __init__(self, c: int, reduction: int = 32) -> None:
        super().__init__()
        mip = max(8, c // reduction)
        self.conv1 = nn.Conv2d(c, mip, 1)
        self.bn1 = nn.BatchNorm2d(mip)
        self.act = nn.Hardswish(inplace=True)
        self.conv_h = nn.Conv2d(mip, c, 1)
        self.conv_w = nn.Conv2d(mip, c, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Multiply by the outer product of the row and column gates."""
        _, _, h, w = x.shape
        x_h = x.mean(dim=3, keepdim=True)  # (b, c, h, 1)
        x_w = x.mean(dim=2, keepdim=True).permute(0, 1, 3, 2)  # (b, c, w, 1)
        y = self.act(self.bn1(self.conv1(torch.cat([x_h, x_w], dim=2))))
        y_h, y_w = torch.split(y, [h, w], dim=2)
        a_h: torch.Tensor = self.conv_h(y_h).sigmoid()
        a_w: torch.Tensor = self.conv_w(y_w.permute(0, 1, 3, 2)).sigmoid()
        return x * a_h * a_w


class ChannelAttention(nn.Module):
    """CBAM channel gate: shared MLP over average- and max-pooled descriptors."""

    def __init__(self, c: int, reduction: int = 16) -> None:
        super().__init__()
        hidden = max(8, c // reduction)
        self.mlp = nn.Sequential(
            nn.Conv2d(c, hidden, 1, bias=False),
            nn.ReLU(inplace=True),
            nn.Conv2d(hidden, c, 1, bias=False),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Gate channels by sigmoid(MLP(avg) + MLP(max))."""
        avg: torch.Tensor = self.mlp(x.mean(dim=(2, 3), keepdim=True))
        mx: torch.Tensor = self.mlp(x.amax(dim=(2, 3), keepdim=True))
        return x * (avg + mx).sigmoid()


class SpatialAttention(nn.Module):
    """CBAM spatial gate: 7x7 conv over channel-wise mean and max maps."""

    def __init__(self, kernel_size: int = 7) -> None:
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel_size, padding=kernel_size // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Gate positions by a saliency mask."""
        desc = torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)
        gate: torch.Tensor = self.conv(desc).sigmoid()
        return x * gate


class CBAM(nn.Module):
    """Convolutional block attention module: channel attention, then spatial attention."""

    def __init__(self, c: int, reduction: int = 16, kernel_size: int = 7) -> None:
        super().__init__()
        self.channel = ChannelAttention(c, reduction)
        self.spatial = SpatialAttention(kernel_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Serial channel-first, spatial-second recalibration."""
        return self.spatial(self.channel(x))  # type: ignore[no-any-return]


def normalize_attention(name: str | None) -> str:
    """Canonical attention name ('none', 'se', 'eca', 'ca', 'cbam'); raises on others."""
    key = "none" if name is None else name.strip().lower()
    aliases = {"coordatt": "ca", "coordinate": "ca", "": "none", "identity": "none"}
    key = aliases.get(key, key)
    if key not in ATTENTION_CHOICES:
        msg = f"unknown attention {name!r}; choose one of {', '.join(ATTENTION_CHOICES)}"
        raise PerceptionError(msg)
    return key


def make_attention(name: str | None, c: int) -> nn.Module:
    """The attention block called ``name`` for ``c`` channels (Identity for 'none')."""
    key = normalize_attention(name)
    if key == "se":
        return SE(c)
    if key == "eca":
        return ECA(c)
    if key == "ca":
        return CoordAtt(c)
    if key == "cbam":
        return CBAM(c)
    return nn.Identity()
