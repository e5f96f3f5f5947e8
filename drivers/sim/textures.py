"""Appearance conditions of paper 001 and the procedural ballast texture.

- ``Ballast``: the moisture/texture conditions of paper 001 Table 12 (dry, wet, a ballast
  of another particle colour/texture, wet + other).
- ``Lighting``: the three acquisition conditions of paper 001 §2.4.3 (strong direct sun,
  overcast, shadow occlusion).
- ``ballast_texture``: a seeded stones texture (Voronoi cells with dark voids, per-stone
  shading, grain), wet ballast darker and more contrasted; ``apply_texture`` writes it to
  a PNG and puts it on a pybullet body with ``changeVisualShape``.
"""

from __future__ import annotations

import enum
import functools
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


class Ballast(enum.Enum):
    """Ballast condition (paper 001 Table 12)."""

    DRY = "dry"
    WET = "wet"
    OTHER = "other"  # different particle colour/texture
    WET_OTHER = "wet_other"

    @property
    def wet(self) -> bool:
        """True for the wet conditions (darker, specular, depth holes on glints)."""
        return self in (Ballast.WET, Ballast.WET_OTHER)

    @property
    def other(self) -> bool:
        """True for the conditions with the other particle colour/texture."""
        return self in (Ballast.OTHER, Ballast.WET_OTHER)


class Lighting(enum.Enum):
    """Lighting condition (paper 001: strong direct sunlight, overcast, shadow occlusion)."""

    SUN = "sun"
    OVERCAST = "overcast"
    SHADOW = "shadow"


# Granite ballast greys; the "other" ballast is a red-brown porphyry with basalt pieces.
_DRY_PALETTE = np.array(
    [
        [0.55, 0.54, 0.52],
        [0.63, 0.62, 0.60],
        [0.47, 0.46, 0.45],
        [0.70, 0.68, 0.64],
        [0.52, 0.49, 0.46],
        [0.40, 0.40, 0.41],
    ]
)
_OTHER_PALETTE = np.array(
    [
        [0.55, 0.36, 0.28],
        [0.46, 0.30, 0.25],
        [0.62, 0.45, 0.36],
        [0.25, 0.24, 0.24],
        [0.50, 0.40, 0.34],
        [0.35, 0.27, 0.24],
    ]
)
# Stones per texture side: the other ballast has a finer grading.
_STONES_PER_SIDE = {False: 26, True: 34}
WET_ALBEDO_SCALE = 0.55


def ballast_texture(ballast: Ballast, seed: int, size_px: int = 1024) -> NDArray[np.uint8]:
    """An (size_px, size_px, 3) RGB stones texture; the same seed gives the same bytes."""
    out: NDArray[np.uint8] = _ballast_texture_cached(ballast, int(seed), int(size_px)).copy()
    return out


@functools.lru_cache(maxsize=16)
def _ballast_texture_cached(ballast: Ballast, seed: int, size_px: int) -> NDArray[np.uint8]:
    rng = np.random.default_rng([seed & 0xFFFFFFFF, 7707, list(Ballast).index(ballast)])
    per_side = _STONES_PER_SIDE[ballast.other]
    n = per_side * per_side
    # Jittered grid of stone centres, tiled 3x3 so the texture wraps without seams.
    gy, gx = np.mgrid[0:per_side, 0:per_side]
    pts = (np.stack([gx.ravel(), gy.ravel()], axis=1) + rng.uniform(0.1, 0.9, (n, 2))) / per_side
    offsets = np.array([[dx, dy] for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.float64)
    tiled = (pts[None, :, :] + offsets[:, None, :]).reshape(-1, 2)
    tree = cKDTree(tiled)
    work = size_px // 2  # stone cells at half resolution, upsampled; grain at full
    u = (np.arange(work) + 0.5) / work
    uu, vv = np.meshgrid(u, u)
    query = np.stack([uu.ravel(), vv.ravel()], axis=1)
    dist, idx = tree.query(query, k=2)
    cell = idx[:, 0] % n
    edge = (dist[:, 1] - dist[:, 0]) * per_side  # 0 on the void between two stones
    palette = _OTHER_PALETTE if ballast.other else _DRY_PALETTE
    stone_rgb = palette[rng.integers(len(palette), size=n)] * rng.uniform(0.85, 1.15, (n, 1))
    # Per-stone facet shading: a random tilt lit from a fixed direction.
    tilt = rng.normal(0.0, 1.0, (n, 2))
    rel = (query - tiled[idx[:, 0]]) * per_side
    shade = 1.0 + 0.35 * np.clip((rel * tilt[cell]).sum(axis=1), -1.0, 1.0)
    void = np.clip(edge / 0.18, 0.0, 1.0) ** 0.6
    rgb = stone_rgb[cell] * (shade * void)[:, None]
    rgb = cv2.resize(rgb.reshape(work, work, 3), (size_px, size_px), interpolation=cv2.INTER_LINEAR)
    rgb = rgb.reshape(-1, 3) * rng.normal(1.0, 0.06, size_px * size_px)[:, None]
    if ballast.wet:
        rgb = np.clip(rgb * WET_ALBEDO_SCALE, 0.0, 1.0) ** 1.15 * 1.05  # darker, more contrast
        rgb[:, 2] *= 1.04
    img: NDArray[np.uint8] = np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8)
    img = img.reshape(size_px, size_px, 3)
    img.setflags(write=False)
    return img


def encode_png(img: NDArray[Any]) -> bytes:
    """PNG bytes of an RGB uint8 or single-channel uint8/uint16 image, with fixed parameters."""
    arr = img[:, :, ::-1] if img.ndim == 3 else img  # RGB -> BGR for OpenCV
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise ValueError("PNG encoding failed")
    return bytes(buf.tobytes())


def apply_texture(client: Any, body_id: int, rgb: NDArray[np.uint8]) -> int:
    """Load ``rgb`` as a texture into the pybullet ``client`` and put it on ``body_id``'s base.

    ``client`` is a ``BulletClient`` (or anything with its methods). Returns the texture id.
    """
    with tempfile.TemporaryDirectory(prefix="cellctl-tex-") as tmp:
        path = Path(tmp) / "ballast.png"
        path.write_bytes(encode_png(rgb))
        tex = int(client.loadTexture(str(path)))
    client.changeVisualShape(body_id, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1])
    return tex
