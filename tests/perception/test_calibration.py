"""Tests of perception.calibration: rendered boards, Zhang, eye-to-hand, the TOML format."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.errors import ConfigError, PerceptionError
from drivers.base import CameraIntrinsics
from perception.calibration import (
    Checkerboard,
    HandEyeConfig,
    board_visible,
    calibrate_eye_to_hand,
    detect_corners,
    read_calibration_toml,
    render_checkerboard,
    write_calibration_toml,
)
from perception.geometry import invert_T, project_camera_points, transform_points
from perception.synth_calibration import calibrate_sim_cell, calibration_errors

REPO = Path(__file__).resolve().parents[2]
INTR = CameraIntrinsics(640, 480, 616.0, 616.0, 319.5, 239.5, (0.06, -0.12, 0.0, 0.0, 0.0))


def _random_board_pose(rng: np.random.Generator, board: Checkerboard) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = (
        Rotation.from_rotvec(np.append(rng.normal(0, 0.35, 2), 0.0))
        * Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))
    ).as_matrix()
    T[:3, 3] = -T[:3, :3] @ board.centre_m() + [
        rng.uniform(-0.1, 0.1),
        rng.uniform(-0.07, 0.07),
        rng.uniform(0.4, 0.65),
    ]
    return T


def test_rendered_corners_detected_in_board_order() -> None:
    """Corners found in rendered views match the projected truth to sub-pixel, in order."""
    board = Checkerboard()
    assert board.inner_corners == (9, 6)
    rng = np.random.default_rng(2)
    n = 0
    while n < 8:
        T = _random_board_pose(rng, board)
        if not board_visible(board, T, INTR):
            continue
        n += 1
        img = render_checkerboard(board, INTR, T, rng)
        uv = detect_corners(img, board)
        assert uv is not None
        truth = project_camera_points(transform_points(T, board.object_points()), INTR)
        err = np.linalg.norm(uv - truth, axis=1)
        assert err.max() < 0.5  # also fails if the order were reversed (a half turn)


def test_blank_image_has_no_board() -> None:
    """An image without a board gives None, not corners."""
    assert detect_corners(np.full((480, 640), 128, dtype=np.uint8), Checkerboard()) is None


def test_symmetric_board_is_refused() -> None:
    """A board with both square counts even or odd has no unique orientation: refused."""
    with pytest.raises(PerceptionError):
        Checkerboard(squares_x=9, squares_y=7)


def test_calibration_recovers_intrinsics_and_T_base_cam() -> None:
    """From 18 rendered AUBO i5 views: K within 1 %, T_base_cam within 2 mm and 0.3°."""
    cal, views = calibrate_sim_cell(18, seed=1)
    e = calibration_errors(cal, views)
    assert e["fx_rel_err"] < 0.01
    assert e["fy_rel_err"] < 0.01
    assert e["cx_err_px"] < 3.0
    assert e["cy_err_px"] < 3.0
    assert e["T_base_cam_translation_err_m"] < 0.002
    assert e["T_base_cam_rotation_err_deg"] < 0.3
    assert cal.reprojection_error_px < 0.3
    assert cal.hand_eye is not None
    assert cal.hand_eye.n_views >= 15


def _exact_views(n: int, seed: int) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Flange poses and exactly projected corners of a board on the flange (eye-to-hand)."""
    board = Checkerboard()
    rng = np.random.default_rng(seed)
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = Rotation.from_euler("xyz", [np.pi + 0.05, 0.03, -1.5]).as_matrix()
    T_base_cam[:3, 3] = (0.45, 0.02, 0.9)
    T_flange_board = np.eye(4)
    T_flange_board[:3, :3] = Rotation.from_euler("xz", [np.pi, 0.2]).as_matrix()
    T_flange_board[:3, 3] = (0.01, -0.1, 0.012)
    flanges, corners = [], []
    while len(flanges) < n:
        T_cb = _random_board_pose(rng, board)
        if not board_visible(board, T_cb, INTR):
            continue
        flanges.append(T_base_cam @ T_cb @ invert_T(T_flange_board))
        corners.append(project_camera_points(transform_points(T_cb, board.object_points()), INTR))
    return flanges, corners, T_base_cam


def test_eye_to_hand_convention() -> None:
    """Fed inverted flange poses, calibrateHandEye returns T_base_cam; fed them as they are
    (the eye-in-hand reading), it does not."""
    flanges, corners, T_true = _exact_views(15, 4)
    board = Checkerboard()
    for refine in (False, True):
        he = calibrate_eye_to_hand(flanges, corners, board, INTR, HandEyeConfig(refine=refine))
        dT = invert_T(T_true) @ np.asarray(he.T_base_cam)
        assert np.linalg.norm(dT[:3, 3]) < 1e-4
        assert np.degrees(np.arccos(np.clip((np.trace(dT[:3, :3]) - 1) / 2, -1, 1))) < 0.01
        assert he.chain_reprojection_error_px < 0.05
    # The wrong convention: base→gripper given where gripper→base is expected.
    T_cb = [
        cv2.solvePnP(board.object_points(), c.reshape(-1, 1, 2), INTR.K, np.array(INTR.distortion))
        for c in corners
    ]
    R_t2c = [cv2.Rodrigues(r)[0] for _, r, _ in T_cb]
    t_t2c = [t for _, _, t in T_cb]
    _, t = cv2.calibrateHandEye(
        [T[:3, :3] for T in flanges], [T[:3, 3] for T in flanges], R_t2c, t_t2c
    )
    assert np.linalg.norm(np.asarray(t).ravel() - T_true[:3, 3]) > 0.05


def test_hand_eye_needs_matching_views() -> None:
    """Mismatched pose and corner lists break the contract."""
    flanges, corners, _ = _exact_views(4, 5)
    with pytest.raises(PerceptionError):
        calibrate_eye_to_hand(flanges[:3], corners, Checkerboard(), INTR)


def test_toml_round_trip_and_repo_files(tmp_path: Path) -> None:
    """A written calibration reads back identically; the repo's calibration files parse."""
    cal, _ = calibrate_sim_cell(15, seed=2)
    path = tmp_path / "tool_cell.toml"
    write_calibration_toml(path, cal)
    back = read_calibration_toml(path)
    assert back.camera == cal.camera
    assert back.intrinsics.fx_px == pytest.approx(cal.intrinsics.fx_px, rel=1e-8)
    assert np.allclose(back.intrinsics.distortion, cal.intrinsics.distortion, atol=1e-9)
    assert np.allclose(back.T_base_cam, cal.T_base_cam, atol=1e-8)
    assert back.reprojection_error_px == pytest.approx(cal.reprojection_error_px, rel=1e-8)
    text = path.read_text()
    for key in ("camera", "width_px", "fx_px", "cy_px", "distortion", "T_base_cam"):
        assert f"{key} =" in text
    for name in ("tool_cell.toml", "log_cell.toml"):
        repo = read_calibration_toml(REPO / "config" / "calibration" / name)
        assert repo.intrinsics.width_px in {640, 1280}


def test_malformed_toml_names_the_key(tmp_path: Path) -> None:
    """A T_base_cam that is no rigid transform is a ConfigError naming the key."""
    src = (REPO / "config" / "calibration" / "tool_cell.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace("[0.0, -1.0, 0.0, 0.45]", "[0.0, -2.0, 0.0, 0.45]"))
    with pytest.raises(ConfigError) as e:
        read_calibration_toml(bad)
    assert e.value.key == "calibration.T_base_cam"
    bad.write_text(src.replace("distortion = [0.0, 0.0, 0.0, 0.0, 0.0]", "distortion = [0.0]"))
    with pytest.raises(ConfigError) as e2:
        read_calibration_toml(bad)
    assert e2.value.key == "calibration.distortion"


def test_zhang_recovers_distortion_from_rendered_views() -> None:
    """Views rendered through a distorted lens give back K within 1 % and k1, k2 closely."""
    from perception.calibration import IntrinsicsConfig, calibrate_intrinsics

    board = Checkerboard()
    rng = np.random.default_rng(9)
    corners = []
    while len(corners) < 16:
        T = _random_board_pose(rng, board)
        if not board_visible(board, T, INTR):
            continue
        uv = detect_corners(render_checkerboard(board, INTR, T, rng), board)
        assert uv is not None
        corners.append(uv)
    cal = calibrate_intrinsics(corners, board, (640, 480), IntrinsicsConfig(min_views=15))
    k = cal.intrinsics
    assert abs(k.fx_px - INTR.fx_px) / INTR.fx_px < 0.01
    assert abs(k.fy_px - INTR.fy_px) / INTR.fy_px < 0.01
    assert k.distortion[0] == pytest.approx(INTR.distortion[0], abs=0.02)
    assert k.distortion[1] == pytest.approx(INTR.distortion[1], abs=0.08)
    assert cal.reprojection_error_px < 0.3
    with pytest.raises(PerceptionError):
        calibrate_intrinsics(corners[:10], board, (640, 480))
