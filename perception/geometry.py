"""3-D geometry of an RGB-D camera: pixel + depth → camera frame → robot base frame.

The camera frame follows OpenCV (x right, y down, z along the optical axis). A pixel
``(u, v)`` with z-depth ``z_m`` (the D435 reports z, not range) is undistorted with the
intrinsics' Brown–Conrady coefficients (``cv2.undistortPoints``), scaled by ``z_m`` and
moved to the base with ``T_base_cam``: ``p_base = T_base_cam @ p_cam``.

Depth over an object is a robust statistic over its *eroded* mask (``cv2.erode`` drops
the mixed pixels along the silhouette, where stereo depth blends object and ground);
holes (depth 0) are ignored; the statistic is the median or a trimmed mean. Too few
valid pixels is an expected outcome (``DepthEstimate.ok`` False with a reason), a mask of
the wrong shape is a broken contract (``PerceptionError``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import PerceptionError
from drivers.base import CameraIntrinsics

FloatArray = NDArray[np.float64]


class DepthReason(StrEnum):
    """Why a masked region has no robust depth (OK when it has one)."""

    OK = ""
    EMPTY_MASK = "empty_mask"
    TOO_FEW_DEPTH_PX = "too_few_depth_px"  # fewer than min_valid_px valid depth readings


def readonly(a: ArrayLike) -> FloatArray:
    """A read-only float64 copy of ``a`` (frozen results hold these)."""
    out: FloatArray = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


def readonly_mask(a: ArrayLike) -> NDArray[np.bool_]:
    """A read-only boolean copy of ``a``."""
    out: NDArray[np.bool_] = np.array(a, dtype=bool)
    out.setflags(write=False)
    return out


def invert_T(T: FloatArray) -> FloatArray:
    """Inverse of a rigid 4×4 transform (``T_a_b`` → ``T_b_a``)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def transform_points(T_a_b: FloatArray, p_b: FloatArray) -> FloatArray:
    """Points (N, 3) in frame b expressed in frame a."""
    p = np.asarray(p_b, dtype=np.float64).reshape(-1, 3)
    out: FloatArray = p @ np.asarray(T_a_b)[:3, :3].T + np.asarray(T_a_b)[:3, 3]
    return out


def _dist(intr: CameraIntrinsics) -> FloatArray:
    d = np.zeros(5)
    d[: len(intr.distortion)] = intr.distortion[:5]
    return d


def undistort_pixels(uv_px: ArrayLike, intr: CameraIntrinsics) -> FloatArray:
    """Normalised image coordinates (N, 2) (x/z, y/z) of distorted pixels (N, 2)."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    if uv.shape[0] == 0:
        return np.zeros((0, 2))
    d = _dist(intr)
    if not np.any(d):
        K = intr.K
        out0: FloatArray = (uv.reshape(-1, 2) - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
        return out0
    # More iterations than OpenCV's default 5: strong radial terms need them to converge.
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    und = cv2.undistortPoints(uv, intr.K, d, None, None, None, crit)
    return np.asarray(und, dtype=np.float64).reshape(-1, 2)


def pixels_to_camera(uv_px: ArrayLike, z_m: ArrayLike, intr: CameraIntrinsics) -> FloatArray:
    """Camera-frame points (N, 3) of pixels (N, 2) at z-depths (N,) or one depth."""
    xy = undistort_pixels(uv_px, intr)
    z = np.broadcast_to(np.asarray(z_m, dtype=np.float64).reshape(-1), (xy.shape[0],))
    return np.column_stack([xy[:, 0] * z, xy[:, 1] * z, z])


def pixels_to_base(
    uv_px: ArrayLike, z_m: ArrayLike, intr: CameraIntrinsics, T_base_cam: FloatArray
) -> FloatArray:
    """Base-frame points (N, 3) of pixels at z-depths: ``T_base_cam @ p_cam``."""
    return transform_points(T_base_cam, pixels_to_camera(uv_px, z_m, intr))


def base_z_map(
    depth_m: NDArray[np.floating], intr: CameraIntrinsics, T_base_cam: FloatArray
) -> FloatArray:
    """Base-frame height z (m) of every pixel of a depth image; NaN where it has no depth."""
    d = np.asarray(depth_m, dtype=np.float64)
    H, W = d.shape
    v, u = np.mgrid[0:H, 0:W]
    xy = undistort_pixels(np.column_stack([u.ravel(), v.ravel()]), intr).reshape(H, W, 2)
    T = np.asarray(T_base_cam, dtype=np.float64)
    # z_base = row 2 of T applied to (x d, y d, d, 1).
    z: FloatArray = d * (T[2, 0] * xy[..., 0] + T[2, 1] * xy[..., 1] + T[2, 2]) + T[2, 3]
    z[~(d > 0.0)] = np.nan
    return z


def temporal_mean_depth(
    depths_m: Sequence[NDArray[np.floating]], min_valid_fraction: float = 0.5
) -> NDArray[np.float32]:
    """Per-pixel mean of depth frames of a still scene over the frames with a value
    (0 = none), and 0 where fewer than ``min_valid_fraction`` of them had one: the
    sensor's temporal filter, noise down by √n."""
    if not depths_m:
        raise PerceptionError("temporal_mean_depth needs at least one frame")
    shapes = {np.shape(d) for d in depths_m}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise PerceptionError(f"depth frames must be (H, W) of one size, got {sorted(shapes)}")
    D = np.stack([np.asarray(d, dtype=np.float64) for d in depths_m])
    valid = D > 0.0
    n = valid.sum(axis=0)
    mean = np.where(valid, D, 0.0).sum(axis=0) / np.maximum(n, 1)
    keep = n >= max(1, int(np.ceil(min_valid_fraction * D.shape[0])))
    return np.where(keep, mean, 0.0).astype(np.float32)


def project_camera_points(p_cam: ArrayLike, intr: CameraIntrinsics) -> FloatArray:
    """Distorted pixels (N, 2) of camera-frame points (N, 3) (``cv2.projectPoints``)."""
    p = np.asarray(p_cam, dtype=np.float64).reshape(-1, 3)
    if p.shape[0] == 0:
        return np.zeros((0, 2))
    uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), intr.K, _dist(intr))
    return np.asarray(uv, dtype=np.float64).reshape(-1, 2)


def project_base_points(
    p_base: ArrayLike, intr: CameraIntrinsics, T_base_cam: FloatArray
) -> FloatArray:
    """Distorted pixels (N, 2) of base-frame points, and nothing for points behind."""
    return project_camera_points(transform_points(invert_T(T_base_cam), np.asarray(p_base)), intr)


# --- robust depth over a mask ------------------------------------------------------------


@dataclass(frozen=True)
class DepthConfig:
    """How depth is taken over a mask: erosion, statistic, and the least valid pixels."""

    erode_px: int = 3  # radius of the erosion; 0 keeps the silhouette
    statistic: Literal["median", "trimmed_mean"] = "median"
    trim_fraction: float = 0.2  # share cut from each tail for the trimmed mean
    min_valid_px: int = 15
    max_depth_m: float = 10.0  # readings beyond this are holes too

    def __post_init__(self) -> None:
        if self.erode_px < 0 or not 0.0 <= self.trim_fraction < 0.5 or self.min_valid_px < 1:
            raise PerceptionError(f"invalid DepthConfig {self}")


@dataclass(frozen=True)
class DepthEstimate:
    """Robust depth of a masked region; ``ok`` False (with ``reason``) when there is none."""

    z_m: float
    n_valid_px: int
    n_mask_px: int
    mad_m: float  # median absolute deviation of the used depths
    ok: bool
    reason: DepthReason = DepthReason.OK


def _check_mask(depth_m: NDArray[np.floating], mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    m = np.asarray(mask)
    if m.shape != np.asarray(depth_m).shape or m.ndim != 2:
        raise PerceptionError(
            f"mask shape {m.shape} does not match depth shape {np.asarray(depth_m).shape}"
        )
    return m.astype(bool)


def erode_mask(mask: NDArray[np.bool_], erode_px: int) -> NDArray[np.bool_]:
    """The mask shrunk by ``erode_px`` pixels (elliptic kernel); empty if it vanishes."""
    m = np.asarray(mask, dtype=bool)
    if erode_px <= 0:
        return m.copy()
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * erode_px + 1, 2 * erode_px + 1))
    out: NDArray[np.bool_] = cv2.erode(m.astype(np.uint8), k, borderValue=0).astype(bool)
    return out


def valid_depth_mask(
    depth_m: NDArray[np.floating], mask: NDArray[np.bool_], cfg: DepthConfig
) -> NDArray[np.bool_]:
    """Pixels of the eroded mask that hold a depth reading (falls back to the raw mask
    when erosion leaves fewer than ``min_valid_px`` valid pixels: thin objects)."""
    m = _check_mask(depth_m, mask)
    d = np.asarray(depth_m, dtype=np.float64)
    has = np.isfinite(d) & (d > 0.0) & (d <= cfg.max_depth_m)
    eroded = erode_mask(m, cfg.erode_px) & has
    if int(eroded.sum()) >= cfg.min_valid_px:
        return eroded
    out: NDArray[np.bool_] = m & has
    return out


def robust_statistic(values: FloatArray, cfg: DepthConfig) -> float:
    """Median or trimmed mean of ``values`` (non-empty)."""
    if cfg.statistic == "median":
        return float(np.median(values))
    v = np.sort(values)
    k = int(cfg.trim_fraction * v.size)
    return float(v[k : v.size - k].mean()) if v.size - 2 * k > 0 else float(np.median(v))


def robust_depth(
    depth_m: NDArray[np.floating], mask: NDArray[np.bool_], cfg: DepthConfig | None = None
) -> DepthEstimate:
    """Depth of a masked object: the robust statistic over its eroded mask, holes ignored."""
    cfg = cfg or DepthConfig()
    m = _check_mask(depth_m, mask)
    n_mask = int(m.sum())
    if n_mask == 0:
        return DepthEstimate(0.0, 0, 0, 0.0, False, DepthReason.EMPTY_MASK)
    sel = valid_depth_mask(depth_m, m, cfg)
    z = np.asarray(depth_m, dtype=np.float64)[sel]
    if z.size < cfg.min_valid_px:
        return DepthEstimate(0.0, int(z.size), n_mask, 0.0, False, DepthReason.TOO_FEW_DEPTH_PX)
    z_hat = robust_statistic(z, cfg)
    mad = float(np.median(np.abs(z - np.median(z))))
    return DepthEstimate(z_hat, int(z.size), n_mask, mad, True)


# --- point clouds ------------------------------------------------------------------------


@dataclass(frozen=True)
class PointCloud:
    """Points of a masked region: pixels (N, 2), camera frame (N, 3), base frame (N, 3)."""

    uv_px: FloatArray
    points_cam_m: FloatArray
    points_base_m: FloatArray

    @property
    def n_points(self) -> int:
        """Number of points."""
        return int(self.points_cam_m.shape[0])


def masked_point_cloud(
    depth_m: NDArray[np.floating],
    mask: NDArray[np.bool_],
    intr: CameraIntrinsics,
    T_base_cam: FloatArray | None = None,
    cfg: DepthConfig | None = None,
    block_px: int = 1,
) -> PointCloud:
    """The eroded, hole-free mask back-projected to 3-D.

    With ``block_px`` > 1 the image is cut into ``block_px``² blocks and each block with
    at least half its pixels valid gives one point: the mean pixel at the mean depth of
    its valid pixels (a box filter: ``block_px``² fewer points, noise down by ``block_px``).
    """
    cfg = cfg or DepthConfig()
    sel = valid_depth_mask(depth_m, mask, cfg)
    d = np.asarray(depth_m, dtype=np.float64)
    if block_px > 1:
        H, W = sel.shape
        b = int(block_px)
        Hb, Wb = H // b, W // b
        s = sel[: Hb * b, : Wb * b].reshape(Hb, b, Wb, b)
        z = np.where(s, d[: Hb * b, : Wb * b].reshape(Hb, b, Wb, b), 0.0)
        vv, uu = np.meshgrid(np.arange(Hb * b), np.arange(Wb * b), indexing="ij")
        cnt = s.sum(axis=(1, 3))
        keep = cnt * 2 >= b * b
        c = np.maximum(cnt, 1)
        z_b = z.sum(axis=(1, 3)) / c
        u_b = np.where(s, uu.reshape(Hb, b, Wb, b), 0).sum(axis=(1, 3)) / c
        v_b = np.where(s, vv.reshape(Hb, b, Wb, b), 0).sum(axis=(1, 3)) / c
        uv = np.column_stack([u_b[keep], v_b[keep]]).astype(np.float64)
        zs = z_b[keep]
    else:
        v, u = np.nonzero(sel)
        uv = np.column_stack([u, v]).astype(np.float64)
        zs = d[v, u]
    p_cam = pixels_to_camera(uv, zs, intr)
    T = np.eye(4) if T_base_cam is None else np.asarray(T_base_cam, dtype=np.float64)
    p_base = transform_points(T, p_cam)
    return PointCloud(
        uv_px=readonly(uv), points_cam_m=readonly(p_cam), points_base_m=readonly(p_base)
    )


def voxel_downsample(points: FloatArray, voxel_m: float) -> FloatArray:
    """Mean point per occupied voxel of edge ``voxel_m`` (also averages depth noise)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if voxel_m <= 0.0 or p.shape[0] == 0:
        return p.copy()
    keys = np.floor(p / voxel_m).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((counts.size, 3))
    np.add.at(sums, inv.reshape(-1), p)
    out: FloatArray = sums / counts[:, None]
    return out
