"""RA-YOLO / YOLOv8 detector and segmenter in plain torch (no detection framework).

Layout (YOLOv8): backbone Conv/C2f stages to P5, an attention slot between the last C2f
(P5) and SPPF (paper 001: CBAM there), a PAN neck (top-down then bottom-up), and an
anchor-free decoupled head with distribution focal loss (``reg_max`` 16) at strides
8/16/32. ``-seg`` models add YOLACT-style mask prototypes (32) and a coefficient branch.

Names: ``yolov8{n,s,m}`` (no attention), ``ra-yolo-{n,s,m}`` (CBAM), each with ``-seg``.
``build_model(name, num_classes, attention=None)`` builds one; ``attention`` overrides the
name's default (none/se/eca/ca/cbam, to rerun paper 001 Table 10).

``forward(x)`` returns ``(feats, mask_coef, protos)``: per level raw maps
(b, 4*reg_max + nc, h, w), mask coefficients (b, 32, A) or None, prototypes
(b, 32, H/4, W/4) or None. ``decode(feats, mask_coef)`` turns them into
(b, 4 + nc [+ 32], A): xyxy boxes in input pixels, sigmoid class scores, coefficients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import torch
from torch import nn

from common.errors import PerceptionError
from perception.assigner import dist2bbox, make_anchors
from perception.attention import make_attention, normalize_attention
from perception.blocks import DFL, SPPF, C2f, Conv, Proto

STRIDES: tuple[int, ...] = (8, 16, 32)
REG_MAX = 16
NUM_MASKS = 32


@dataclass(frozen=True)
class Scale:
    """Depth and width multiples and the channel cap of one model size."""

    depth: float
    width: float
    max_channels: int


SCALES: dict[str, Scale] = {
    "n": Scale(0.33, 0.25, 1024),
    "s": Scale(0.33, 0.50, 1024),
    "m": Scale(0.67, 0.75, 768),
}


@dataclass(frozen=True)
class ModelSpec:
    """What a model name means: size, task, attention block."""

    name: str
    scale: str
    segment: bool
    attention: str


def parse_model_name(name: str, attention: str | None = None) -> ModelSpec:
    """Split ``ra-yolo-n-seg`` style names; ``attention`` overrides the name's default."""
    key = name.strip().lower()
    segment = key.endswith("-seg")
    base = key.removesuffix("-seg")
    if base.startswith("ra-yolo-"):
        scale, default_att = base.removeprefix("ra-yolo-"), "cbam"
    elif base.startswith("yolov8"):
        scale, default_att = base.removeprefix("yolov8"), "none"
    else:
        scale, default_att = "", ""
    if scale not in SCALES:
        msg = f"unknown model {name!r}; use ra-yolo-{{n,s,m}} or yolov8{{n,s,m}}, optional -seg"
        raise PerceptionError(msg)
    att = normalize_attention(attention) if attention is not None else default_att
    return ModelSpec(name=key, scale=scale, segment=segment, attention=att)


def _ch(c: int, s: Scale) -> int:
    """Channels of a layer: capped, scaled by width, rounded up to a multiple of 8."""
    return int(math.ceil(min(c, s.max_channels) * s.width / 8) * 8)


def _n(n: int, s: Scale) -> int:
    """Repeats of a C2f block scaled by depth."""
    return max(round(n * s.depth), 1)


class Detect(nn.Module):
    """Decoupled anchor-free head: a box (DFL) branch and a class branch per level."""

    def __init__(self, nc: int, ch: tuple[int, ...], reg_max: int = REG_MAX) -> None:
        super().__init__()
        self.nc = nc
        self.reg_max = reg_max
        self.no = nc + 4 * reg_max
        c2 = max(16, ch[0] // 4, reg_max * 4)
        c3 = max(ch[0], min(nc, 100))
        self.cv2 = nn.ModuleList(
            nn.Sequential(Conv(x, c2, 3), Conv(c2, c2, 3), nn.Conv2d(c2, 4 * reg_max, 1))
            for x in ch
        )
        self.cv3 = nn.ModuleList(
            nn.Sequential(Conv(x, c3, 3), Conv(c3, c3, 3), nn.Conv2d(c3, nc, 1)) for x in ch
        )
        self.dfl = DFL(reg_max)

    def forward(self, xs: list[torch.Tensor]) -> list[torch.Tensor]:
        """Raw (b, 4*reg_max + nc, h, w) maps per level."""
        return [
            torch.cat((box(x), cls(x)), 1)
            for x, box, cls in zip(xs, self.cv2, self.cv3, strict=True)
        ]

    @torch.no_grad()
    def init_bias(self, imgsz: int = 640) -> None:
        """Box logits start at 1; class priors at ~5 objects per image over the grid."""
        for box, cls, s in zip(self.cv2, self.cv3, STRIDES, strict=True):
            box_out = cast(nn.Conv2d, cast(nn.Sequential, box)[-1])
            cls_out = cast(nn.Conv2d, cast(nn.Sequential, cls)[-1])
            assert box_out.bias is not None
            assert cls_out.bias is not None
            box_out.bias.data[:] = 1.0
            cls_out.bias.data[: self.nc] = math.log(5 / self.nc / (imgsz / s) ** 2)


class YOLOModel(nn.Module):
    """YOLOv8-layout network with a selectable P5 attention block and optional mask head."""

    def __init__(self, spec: ModelSpec, num_classes: int) -> None:
        super().__init__()
        if num_classes < 1:
            msg = f"num_classes must be >= 1, got {num_classes}"
            raise PerceptionError(msg)
        s = SCALES[spec.scale]
        self.spec = spec
        self.nc = num_classes
        self.strides = STRIDES
        c1, c2, c3, c4, c5 = (_ch(c, s) for c in (64, 128, 256, 512, 1024))
        # Backbone.
        self.stem = Conv(3, c1, 3, 2)
        self.b1 = nn.Sequential(Conv(c1, c2, 3, 2), C2f(c2, c2, _n(3, s), True))
        self.b2 = nn.Sequential(Conv(c2, c3, 3, 2), C2f(c3, c3, _n(6, s), True))  # P3
        self.b3 = nn.Sequential(Conv(c3, c4, 3, 2), C2f(c4, c4, _n(6, s), True))  # P4
        self.b4 = nn.Sequential(Conv(c4, c5, 3, 2), C2f(c5, c5, _n(3, s), True))  # P5
        self.attention = make_attention(spec.attention, c5)
        self.sppf = SPPF(c5, c5, 5)
        # PAN neck.
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.td4 = C2f(c5 + c4, c4, _n(3, s))
        self.td3 = C2f(c4 + c3, c3, _n(3, s))
        self.down3 = Conv(c3, c3, 3, 2)
        self.bu4 = C2f(c3 + c4, c4, _n(3, s))
        self.down4 = Conv(c4, c4, 3, 2)
        self.bu5 = C2f(c4 + c5, c5, _n(3, s))
        self.detect = Detect(num_classes, (c3, c4, c5))
        self.detect.init_bias()
        self.proto: Proto | None = None
        self.coef: nn.ModuleList | None = None
        if spec.segment:
            npr = _ch(256, s)
            self.proto = Proto(c3, npr, NUM_MASKS)
            c_m = max(c3 // 4, NUM_MASKS)
            self.coef = nn.ModuleList(
                nn.Sequential(Conv(x, c_m, 3), Conv(c_m, c_m, 3), nn.Conv2d(c_m, NUM_MASKS, 1))
                for x in (c3, c4, c5)
            )

    @property
    def reg_max(self) -> int:
        """Bins of the box distribution."""
        return self.detect.reg_max

    def forward(
        self, x: torch.Tensor
    ) -> tuple[list[torch.Tensor], torch.Tensor | None, torch.Tensor | None]:
        """Raw head maps per level, mask coefficients (b, 32, A), prototypes (b, 32, h, w)."""
        x = self.stem(x)
        x = self.b1(x)
        p3 = self.b2(x)
        p4 = self.b3(p3)
        p5 = self.sppf(self.attention(self.b4(p4)))
        t4 = self.td4(torch.cat((self.up(p5), p4), 1))
        n3 = self.td3(torch.cat((self.up(t4), p3), 1))
        n4 = self.bu4(torch.cat((self.down3(n3), t4), 1))
        n5 = self.bu5(torch.cat((self.down4(n4), p5), 1))
        levels = [n3, n4, n5]
        feats = self.detect(levels)
        if self.proto is None or self.coef is None:
            return feats, None, None
        b = n3.shape[0]
        coef = torch.cat(
            [m(lv).view(b, NUM_MASKS, -1) for m, lv in zip(self.coef, levels, strict=True)], 2
        )
        return feats, coef, self.proto(n3)

    def decode(
        self, feats: list[torch.Tensor], mask_coef: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(b, 4 + nc [+ 32], A): xyxy boxes in input px, class probabilities, coefficients."""
        b = feats[0].shape[0]
        anchors, strides = make_anchors(feats, self.strides)
        cat = torch.cat([f.view(b, self.detect.no, -1) for f in feats], 2)
        box, cls = torch.split(cat, [4 * self.reg_max, self.nc], dim=1)
        dist = self.detect.dfl(box)
        xyxy = dist2bbox(dist, anchors.t().unsqueeze(0), dim=1) * strides.t()
        out = [xyxy, cls.sigmoid()]
        if mask_coef is not None:
            out.append(mask_coef)
        return torch.cat(out, 1)

    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Decoded predictions and prototypes for an input batch (no grad)."""
        with torch.no_grad():
            feats, coef, protos = self.forward(x)
            return self.decode(feats, coef), protos

    def fuse(self) -> YOLOModel:
        """Fold every Conv-BN pair into one conv (inference only; call in eval mode)."""
        for m in self.modules():
            if isinstance(m, Conv):
                m.fuse_bn()
        return self


def build_model(name: str, num_classes: int, attention: str | None = None) -> YOLOModel:
    """Build ``yolov8n``, ``ra-yolo-s-seg`` etc. with ``num_classes`` classes."""
    return YOLOModel(parse_model_name(name, attention), num_classes)


def count_parameters(model: nn.Module) -> int:
    """Number of parameters (trainable or not)."""
    return sum(p.numel() for p in model.parameters())
