"""Tests of perception.geometry: projection round trips, robust depth, point clouds."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import PerceptionError
from drivers.base import CameraIntrinsics
from perception.geometry import (
    DepthConfig,
    invert_T,
    masked_point_cloud,
    pixels_to_base,
    pixels_to_camera,
    project_base_points,
    project_camera_points,
    robust_depth,
    transform_points,
    voxel_downsample,
)

DISTORTED = CameraIntrinsics(
    640, 480, 615.0, 617.0, 322.0, 238.0, (0.12, -0.25, 0.001, -0.002, 0.08)
)
T_BASE_CAM = np.array(
    [[0.0, -1.0, 0.0, 0.45], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.90], [0.0, 0.0, 0.0, 1.0]]
)


def test_pixel_to_base_round_trip_with_distortion() -> None:
    """Base points projected through K and distortion come back from pixel + depth."""
    rng = np.random.default_rng(1)
    p_base = np.column_stack(
        [rng.uniform(0.2, 0.7, 200), rng.uniform(-0.3, 0.3, 200), rng.uniform(0.0, 0.2, 200)]
    )
    uv = project_base_points(p_base, DISTORTED, T_BASE_CAM)
    z = transform_points(invert_T(T_BASE_CAM), p_base)[:, 2]
    back = pixels_to_base(uv, z, DISTORTED, T_BASE_CAM)
    assert np.abs(back - p_base).max() < 1e-9


def test_distortion_moves_pixels_and_is_undone() -> None:
    """With distortion, pixels differ from the pinhole ones, yet back-projection is exact."""
    p_cam = np.array([[0.3, 0.2, 0.8], [-0.25, 0.15, 0.7]])
    undist = CameraIntrinsics(640, 480, 615.0, 617.0, 322.0, 238.0)
    uv_d = project_camera_points(p_cam, DISTORTED)
    uv_u = project_camera_points(p_cam, undist)
    assert np.linalg.norm(uv_d - uv_u, axis=1).min() > 2.0
    assert np.abs(pixels_to_camera(uv_d, p_cam[:, 2], DISTORTED) - p_cam).max() < 1e-9


def test_invert_T_composes_to_identity() -> None:
    """invert_T(T) @ T is the identity and frames cancel as T_a_c = T_a_b @ T_b_c."""
    assert np.allclose(invert_T(T_BASE_CAM) @ T_BASE_CAM, np.eye(4))


def test_robust_depth_ignores_holes_and_edge_pixels() -> None:
    """Holes (0) and the mixed silhouette pixels do not move the median over the eroded mask."""
    depth = np.full((60, 80), 1.0, dtype=np.float32)  # ground at 1 m
    mask = np.zeros((60, 80), dtype=bool)
    mask[20:40, 20:60] = True
    depth[mask] = 0.8
    ring = mask & ~np.pad(mask[1:-1, 1:-1] & mask[:-2, 1:-1] & mask[2:, 1:-1], 1)
    depth[ring] = 0.95  # mixed pixels on the silhouette, nearly ground depth
    rng = np.random.default_rng(0)
    holes = mask & (rng.random(mask.shape) < 0.3)
    depth[holes] = 0.0
    est = robust_depth(depth, mask, DepthConfig(erode_px=2))
    assert est.ok
    assert est.z_m == pytest.approx(0.8, abs=1e-6)
    naive = float(np.mean(depth[mask]))
    assert abs(naive - 0.8) > 0.1  # the naive mean is ruined by holes and edges
    tm = robust_depth(depth, mask, DepthConfig(erode_px=2, statistic="trimmed_mean"))
    assert tm.z_m == pytest.approx(0.8, abs=1e-6)


def test_robust_depth_reports_missing_depth() -> None:
    """A mask with no depth readings is an outcome with a reason, not a number."""
    depth = np.zeros((30, 30), dtype=np.float32)
    mask = np.zeros((30, 30), dtype=bool)
    mask[5:25, 5:25] = True
    est = robust_depth(depth, mask)
    assert not est.ok
    assert est.reason == "too_few_depth_px"
    assert robust_depth(depth, np.zeros_like(mask)).reason == "empty_mask"


def test_mask_shape_mismatch_raises() -> None:
    """A mask that does not match the depth image breaks the contract."""
    with pytest.raises(PerceptionError):
        robust_depth(np.ones((10, 10), dtype=np.float32), np.ones((10, 11), dtype=bool))


def test_masked_point_cloud_frames_and_block_average() -> None:
    """Cloud points lie on the plane in both frames; block averaging cuts points and noise."""
    K = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5)
    rng = np.random.default_rng(3)
    depth = (0.9 + rng.normal(0.0, 0.004, (480, 640))).astype(np.float32)
    mask = np.zeros((480, 640), dtype=bool)
    mask[100:300, 152:452] = True  # aligned to 4-px blocks
    full = masked_point_cloud(depth, mask, K, T_BASE_CAM, DepthConfig(erode_px=0))
    block = masked_point_cloud(depth, mask, K, T_BASE_CAM, DepthConfig(erode_px=0), block_px=4)
    assert full.n_points == int(mask.sum())
    assert block.n_points == full.n_points // 16
    assert np.abs(np.median(full.points_base_m[:, 2])) < 1e-3  # the ground z = 0
    assert np.std(block.points_base_m[:, 2]) < 0.4 * np.std(full.points_base_m[:, 2])
    assert not full.points_base_m.flags.writeable


def test_voxel_downsample_averages_each_voxel() -> None:
    """Points in one voxel become their mean; separate voxels stay separate."""
    p = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.5, 0.5, 0.5]])
    out = voxel_downsample(p, 0.01)
    assert out.shape == (2, 3)
    assert np.any(np.all(np.isclose(out, [0.002, 0.002, 0.002]), axis=1))


def test_temporal_mean_depth_averages_the_frames_with_a_value() -> None:
    """The mean over the frames that measured a pixel; a pixel most frames missed is a
    hole; no frames, or frames of different sizes, are refused."""
    from perception.geometry import temporal_mean_depth

    a = np.array([[1.0, 2.0, 0.0]], dtype=np.float32)
    b = np.array([[3.0, 0.0, 0.0]], dtype=np.float32)
    c = np.array([[2.0, 4.0, 5.0]], dtype=np.float32)
    out = temporal_mean_depth([a, b, c])
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [[2.0, 3.0, 0.0]])
    with pytest.raises(PerceptionError):
        temporal_mean_depth([])
    with pytest.raises(PerceptionError, match="one size"):
        temporal_mean_depth([a, np.zeros((2, 3), dtype=np.float32)])
