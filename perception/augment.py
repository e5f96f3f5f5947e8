"""Image and label augmentation for training (numpy + OpenCV): letterbox, Mosaic, affine, HSV, flip.

Labels travel as ``Instances``: class ids, xyxy boxes in pixels of the current image, and
for segmentation one (k, 2) pixel polygon per instance. Every transform maps boxes and
polygons together; boxes of polygon instances are recomputed from the clipped polygon.
All randomness comes from a ``numpy.random.Generator`` handed in, so a sample is
reproducible from (seed, epoch, index).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float32]
UInt8Image = NDArray[Any]  # uint8 (H, W, 3) BGR; OpenCV's MatLike typing is wider
PAD_VALUE = 114


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation strengths (YOLOv8 defaults; paper 001 adds Mosaic and scaling)."""

    hsv_h: float = 0.015
    hsv_s: float = 0.7
    hsv_v: float = 0.4
    degrees: float = 0.0
    translate: float = 0.1
    scale: float = 0.5
    shear: float = 0.0
    fliplr: float = 0.5
    mosaic: float = 1.0


@dataclass
class Instances:
    """Labels of one image: classes (n,), xyxy px boxes (n, 4), optional px polygons."""

    cls: NDArray[np.int64]
    boxes: FloatArray
    segments: list[FloatArray] | None = field(default=None)

    def __len__(self) -> int:
        return int(self.cls.shape[0])

    def select(self, keep: NDArray[np.bool_]) -> Instances:
        """The instances where ``keep`` is true."""
        segs = (
            None
            if self.segments is None
            else [s for s, k in zip(self.segments, keep, strict=True) if k]
        )
        return Instances(self.cls[keep], self.boxes[keep], segs)

    def shifted(self, dx: float, dy: float, sx: float = 1.0, sy: float = 1.0) -> Instances:
        """Scale by (sx, sy) then shift by (dx, dy) pixels."""
        gain = np.array([sx, sy, sx, sy], dtype=np.float32)
        off = np.array([dx, dy, dx, dy], dtype=np.float32)
        boxes = self.boxes * gain + off
        segs = None
        if self.segments is not None:
            segs = [
                s * np.array([sx, sy], dtype=np.float32) + np.array([dx, dy], dtype=np.float32)
                for s in self.segments
            ]
        return Instances(self.cls.copy(), boxes.astype(np.float32), segs)

    @staticmethod
    def concat(items: list[Instances], segment: bool) -> Instances:
        """Join the instances of several images (already in one coordinate frame)."""
        if not items:
            return empty_instances(segment)
        cls = np.concatenate([i.cls for i in items])
        boxes = np.concatenate([i.boxes for i in items]).astype(np.float32)
        segs: list[FloatArray] | None = None
        if segment:
            segs = [s for i in items for s in (i.segments or [])]
        return Instances(cls, boxes.reshape(-1, 4), segs)


def empty_instances(segment: bool) -> Instances:
    """No objects."""
    return Instances(np.zeros(0, np.int64), np.zeros((0, 4), np.float32), [] if segment else None)


def letterbox(
    img: UInt8Image, new_hw: tuple[int, int], color: int = PAD_VALUE
) -> tuple[UInt8Image, float, tuple[float, float]]:
    """Resize keeping aspect into ``new_hw``, pad centred; returns image, gain, (pad_x, pad_y)."""
    h, w = img.shape[:2]
    gain = min(new_hw[0] / h, new_hw[1] / w)
    nw, nh = round(w * gain), round(h * gain)
    if (nw, nh) != (w, h):
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
    pad_x, pad_y = (new_hw[1] - nw) / 2, (new_hw[0] - nh) / 2
    top, bottom = round(pad_y - 0.1), round(pad_y + 0.1)
    left, right = round(pad_x - 0.1), round(pad_x + 0.1)
    out = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(color,) * 3)
    return np.ascontiguousarray(out), gain, (float(left), float(top))


def augment_hsv(img: UInt8Image, cfg: AugmentConfig, rng: np.random.Generator) -> UInt8Image:
    """Random hue, saturation, value gains through lookup tables (BGR in, BGR out)."""
    gains = rng.uniform(-1, 1, 3) * np.array([cfg.hsv_h, cfg.hsv_s, cfg.hsv_v]) + 1
    hue, sat, val = cv2.split(cv2.cvtColor(img, cv2.COLOR_BGR2HSV))
    x = np.arange(256, dtype=np.float32)
    lut_h = ((x * gains[0]) % 180).astype(np.uint8)
    lut_s = np.clip(x * gains[1], 0, 255).astype(np.uint8)
    lut_v = np.clip(x * gains[2], 0, 255).astype(np.uint8)
    hsv = cv2.merge((cv2.LUT(hue, lut_h), cv2.LUT(sat, lut_s), cv2.LUT(val, lut_v)))
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)


def fliplr(img: UInt8Image, inst: Instances) -> tuple[UInt8Image, Instances]:
    """Mirror the image and labels about the vertical centre line."""
    w = img.shape[1]
    boxes = inst.boxes.copy()
    boxes[:, [0, 2]] = w - inst.boxes[:, [2, 0]]
    segs = None
    if inst.segments is not None:
        segs = [np.stack((w - s[:, 0], s[:, 1]), 1).astype(np.float32) for s in inst.segments]
    return np.ascontiguousarray(img[:, ::-1]), Instances(inst.cls.copy(), boxes, segs)


def _resample(seg: FloatArray, n: int = 200) -> FloatArray:
    """Interpolate a closed polygon to ``n`` points (so clipping keeps its extent)."""
    closed = np.concatenate((seg, seg[:1]), 0)
    d = np.r_[0, np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))]
    if d[-1] <= 0:
        return np.repeat(seg[:1], n, 0).astype(np.float32)
    t = np.linspace(0, d[-1], n, endpoint=False)
    return np.stack((np.interp(t, d, closed[:, 0]), np.interp(t, d, closed[:, 1])), 1).astype(
        np.float32
    )


def box_candidates(
    before: FloatArray,
    after: FloatArray,
    wh_thr: float = 2,
    ar_thr: float = 100,
    area_thr: float = 0.1,
) -> NDArray[np.bool_]:
    """Boxes that survive a transform: wide and tall enough, not slivers, area kept."""
    w1, h1 = before[:, 2] - before[:, 0], before[:, 3] - before[:, 1]
    w2, h2 = after[:, 2] - after[:, 0], after[:, 3] - after[:, 1]
    ar = np.maximum(w2 / (h2 + 1e-16), h2 / (w2 + 1e-16))
    return (w2 > wh_thr) & (h2 > wh_thr) & (w2 * h2 / (w1 * h1 + 1e-16) > area_thr) & (ar < ar_thr)


def random_affine(
    img: UInt8Image,
    inst: Instances,
    cfg: AugmentConfig,
    rng: np.random.Generator,
    out_hw: tuple[int, int],
) -> tuple[UInt8Image, Instances]:
    """Random rotation, scale, shear and translation into an ``out_hw`` canvas.

    The centre of the input lands near the centre of the output, so a (2s)^2 Mosaic canvas
    warped into s x s is cropped around its stitching point.
    """
    h_in, w_in = img.shape[:2]
    oh, ow = out_hw
    c = np.eye(3)
    c[0, 2], c[1, 2] = -w_in / 2, -h_in / 2
    r = np.eye(3)
    a = rng.uniform(-cfg.degrees, cfg.degrees)
    s = rng.uniform(1 - cfg.scale, 1 + cfg.scale)
    r[:2] = cv2.getRotationMatrix2D(angle=a, center=(0, 0), scale=s)
    sh = np.eye(3)
    sh[0, 1] = math.tan(math.radians(rng.uniform(-cfg.shear, cfg.shear)))
    sh[1, 0] = math.tan(math.radians(rng.uniform(-cfg.shear, cfg.shear)))
    t = np.eye(3)
    t[0, 2] = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * ow
    t[1, 2] = rng.uniform(0.5 - cfg.translate, 0.5 + cfg.translate) * oh
    m = t @ sh @ r @ c
    out = cv2.warpAffine(img, m[:2], dsize=(ow, oh), borderValue=(PAD_VALUE,) * 3)
    if len(inst) == 0:
        return out, inst
    if inst.segments is not None:
        segs = []
        boxes = np.zeros((len(inst), 4), np.float32)
        for i, seg in enumerate(inst.segments):
            pts = _resample(seg)
            pts = pts @ m[:2, :2].T.astype(np.float32) + m[:2, 2].astype(np.float32)
            pts[:, 0] = pts[:, 0].clip(0, ow)
            pts[:, 1] = pts[:, 1].clip(0, oh)
            segs.append(pts.astype(np.float32))
            boxes[i] = (pts[:, 0].min(), pts[:, 1].min(), pts[:, 0].max(), pts[:, 1].max())
        new = Instances(inst.cls.copy(), boxes, segs)
    else:
        x1, y1, x2, y2 = inst.boxes.T
        pts = np.stack([x1, y1, x2, y1, x2, y2, x1, y2], 1).reshape(-1, 2)
        corners = (pts @ m[:2, :2].T + m[:2, 2]).reshape(-1, 4, 2)
        boxes = np.concatenate((corners.min(1), corners.max(1)), 1)
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, ow)
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, oh)
        new = Instances(inst.cls.copy(), boxes.astype(np.float32), None)
    keep = box_candidates(inst.boxes * s, new.boxes)
    return out, new.select(keep)


def mosaic4(
    images: list[UInt8Image],
    labels: list[Instances],
    size: int,
    rng: np.random.Generator,
    segment: bool,
) -> tuple[UInt8Image, Instances]:
    """Stitch four images around a random centre of a (2*size)^2 canvas (paper 001 §2.3.3)."""
    s = size
    yc, xc = (int(rng.uniform(0.5 * s, 1.5 * s)) for _ in range(2))
    canvas = np.full((2 * s, 2 * s, 3), PAD_VALUE, dtype=np.uint8)
    parts: list[Instances] = []
    for i, (img, inst) in enumerate(zip(images, labels, strict=True)):
        h, w = img.shape[:2]
        if i == 0:  # top left
            x1a, y1a, x2a, y2a = max(xc - w, 0), max(yc - h, 0), xc, yc
            x1b, y1b, x2b, y2b = w - (x2a - x1a), h - (y2a - y1a), w, h
        elif i == 1:  # top right
            x1a, y1a, x2a, y2a = xc, max(yc - h, 0), min(xc + w, 2 * s), yc
            x1b, y1b, x2b, y2b = 0, h - (y2a - y1a), min(w, x2a - x1a), h
        elif i == 2:  # bottom left
            x1a, y1a, x2a, y2a = max(xc - w, 0), yc, xc, min(2 * s, yc + h)
            x1b, y1b, x2b, y2b = w - (x2a - x1a), 0, w, min(y2a - y1a, h)
        else:  # bottom right
            x1a, y1a, x2a, y2a = xc, yc, min(xc + w, 2 * s), min(2 * s, yc + h)
            x1b, y1b, x2b, y2b = 0, 0, min(w, x2a - x1a), min(y2a - y1a, h)
        canvas[y1a:y2a, x1a:x2a] = img[y1b:y2b, x1b:x2b]
        parts.append(inst.shifted(x1a - x1b, y1a - y1b))
    merged = Instances.concat(parts, segment)
    merged.boxes[:, [0, 2]] = merged.boxes[:, [0, 2]].clip(0, 2 * s)
    merged.boxes[:, [1, 3]] = merged.boxes[:, [1, 3]].clip(0, 2 * s)
    return canvas, merged


def polygons_to_masks(
    segments: list[FloatArray], hw: tuple[int, int], downsample: int = 4
) -> NDArray[np.uint8]:
    """Rasterise pixel polygons into (n, h/ds, w/ds) 0/1 masks."""
    h, w = hw[0] // downsample, hw[1] // downsample
    out = np.zeros((len(segments), h, w), np.uint8)
    for i, seg in enumerate(segments):
        pts = np.round(seg / downsample).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(out[i], [pts], color=1)
    return out
