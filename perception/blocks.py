"""Building blocks of the YOLOv8 layout in plain torch: Conv-BN-SiLU, C2f, SPPF, DFL, Proto.

Shapes follow NCHW. ``Conv.fuse_bn()`` folds the batch norm into the convolution for
inference (``perception.model.YOLOModel.fuse``).
"""

from __future__ import annotations

import torch
from torch import nn


def autopad(k: int, p: int | None = None, d: int = 1) -> int:
    """Padding that keeps the spatial size for an odd kernel ``k`` at dilation ``d``."""
    if d > 1:
        k = d * (k - 1) + 1
    return k // 2 if p is None else p


class Conv(nn.Module):
    """Convolution, batch norm, SiLU; after ``fuse_bn()`` the norm lives in the conv bias."""

    def __init__(
        self, c1: int, c2: int, k: int = 1, s: int = 1, *, p: int | None = None, g: int = 1
    ) -> None:
        super().__init__()
        self.conv = nn.Conv2d(c1, c2, k, s, autopad(k, p), groups=g, bias=False)
        self.bn: nn.BatchNorm2d | None = nn.BatchNorm2d(c2, eps=1e-3, momentum=0.03)
        self.act = nn.SiLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply conv, norm (unless fused) and activation."""
        y = self.conv(x)
        if self.bn is not None:
            y = self.bn(y)
        return self.act(y)  # type: ignore[no-any-return]

    @torch.no_grad()
    def fuse_bn(self) -> None:
        """Fold the batch norm's affine and running statistics into the conv weights."""
        if self.bn is None:
            return
        bn = self.bn
        conv = self.conv
        var = bn.running_var if bn.running_var is not None else torch.ones_like(bn.weight)
        mean = bn.running_mean if bn.running_mean is not None else torch.zeros_like(bn.weight)
        scale = bn.weight / torch.sqrt(var + bn.eps)
        fused = nn.Conv2d(
            conv.in_channels,
            conv.out_channels,
            conv.kernel_size,  # type: ignore[arg-type]
            conv.stride,  # type: ignore[arg-type]
            conv.padding,  # type: ignore[arg-type]
            groups=conv.groups,
            bias=True,
        ).to(conv.weight.device, conv.weight.dtype)
        fused.weight.copy_(conv.weight * scale.reshape(-1, 1, 1, 1))
        bias = conv.bias if conv.bias is not None else torch.zeros_like(mean)
        assert fused.bias is not None
        fused.bias.copy_(bn.bias + (bias - mean) * scale)
        self.conv = fused
        self.bn = None


class Bottleneck(nn.Module):
    """Two 3x3 convs with an optional residual connection (used inside C2f)."""

    def __init__(self, c1: int, c2: int, shortcut: bool = True, e: float = 1.0) -> None:
        super().__init__()
        c_ = int(c2 * e)
        self.cv1 = Conv(c1, c_, 3, 1)
        self.cv2 = Conv(c_, c2, 3, 1)
        self.add = shortcut and c1 == c2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Residual (when shapes allow) of the two convs."""
        y: torch.Tensor = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C2f(nn.Module):
    """CSP bottleneck with two convs: split, a chain of bottlenecks, concat every stage."""

    def __init__(self, c1: int, c2: int, n: int = 1, shortcut: bool = False) -> None:
        super().__init__()
        self.c = c2 // 2
        self.cv1 = Conv(c1, 2 * self.c, 1, 1)
        self.cv2 = Conv((2 + n) * self.c, c2, 1)
        self.m = nn.ModuleList(Bottleneck(self.c, self.c, shortcut, e=1.0) for _ in range(n))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Split the first conv's output, run the chain, concat all partial outputs."""
        y = list(self.cv1(x).chunk(2, 1))
        for m in self.m:
            y.append(m(y[-1]))
        return self.cv2(torch.cat(y, 1))  # type: ignore[no-any-return]


class SPPF(nn.Module):
    """Spatial pyramid pooling, fast: three chained k x k max pools concatenated."""

    def __init__(self, c1: int, c2: int, k: int = 5) -> None:
        super().__init__()
        c_ = c1 // 2
        self.cv1 = Conv(c1, c_, 1, 1)
        self.cv2 = Conv(c_ * 4, c2, 1, 1)
        self.m = nn.MaxPool2d(kernel_size=k, stride=1, padding=k // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Pool three times and fuse the pyramid."""
        y = [self.cv1(x)]
        for _ in range(3):
            y.append(self.m(y[-1]))
        return self.cv2(torch.cat(y, 1))  # type: ignore[no-any-return]


class DFL(nn.Module):
    """Distribution focal loss integral: expected value of a softmax over ``reg_max`` bins."""

    def __init__(self, reg_max: int = 16) -> None:
        super().__init__()
        self.reg_max = reg_max
        self.register_buffer("proj", torch.arange(reg_max, dtype=torch.float32), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map (b, 4*reg_max, a) logits to (b, 4, a) distances in grid cells."""
        b, _, a = x.shape
        p = x.view(b, 4, self.reg_max, a).softmax(2)
        proj = self.get_buffer("proj")
        return torch.einsum("bkra,r->bka", p, proj.to(p.dtype))


class Proto(nn.Module):
    """YOLACT-style mask prototypes at 1/4 of the input size (upsampled from P3)."""

    def __init__(self, c1: int, c_: int = 256, c2: int = 32) -> None:
        super().__init__()
        self.cv1 = Conv(c1, c_, 3)
        self.upsample = nn.ConvTranspose2d(c_, c_, 2, 2, 0, bias=True)
        self.cv2 = Conv(c_, c_, 3)
        self.cv3 = Conv(c_, c2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(b, c1, h, w) at stride 8 -> (b, c2, 2h, 2w) prototypes at stride 4."""
        return self.cv3(self.cv2(self.upsample(self.cv1(x))))  # type: ignore[no-any-return]
