"""Synthetic calibration views of the simulated tool cell, with the truth beside them.

- ``render_calibration_views``: ≥ 15 AUBO i5 flange poses (``planning.kinematics.AUBO_I5``,
  IK-checked) carry a 10 × 7 board under the tool-cell camera; the views are rendered by
  ``perception.calibration.render_checkerboard`` with the simulated D435i's intrinsics.
- ``calibrate_sim_cell``: those views calibrated (Zhang + eye-to-hand);
  ``calibration_errors``: the result against the simulation's truth.

With ``perception.synth`` this is the synthetic-data side of perception: the only
perception modules that import ``drivers.sim`` (inside the functions).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from drivers.base import CameraIntrinsics
from perception.calibration import (
    CellCalibration,
    Checkerboard,
    board_visible,
    calibrate_cell,
    render_checkerboard,
)
from perception.geometry import FloatArray, invert_T
from perception.registration import rotation_angle_rad

# Tool-cell camera (config/calibration/tool_cell.toml), tilted a little so that no axis
# of the ground truth is trivially aligned.
T_TOOL_CAM = np.array(
    [[0.0, -1.0, 0.0, 0.45], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.90], [0.0, 0.0, 0.0, 1.0]]
)


def sim_intrinsics(width_px: int, height_px: int) -> CameraIntrinsics:
    """The simulated D435i's colour intrinsics at ``width_px`` × ``height_px``."""
    from drivers.sim.camera import intrinsics_for

    return intrinsics_for(width_px, height_px)


def tool_cell_camera_truth(seed: int = 0) -> FloatArray:
    """The ground-truth ``T_base_cam`` of the simulated tool cell (config pose, tilted)."""
    rng = np.random.default_rng([seed, 17])
    T = T_TOOL_CAM.copy()
    # Mounted within about a degree and a centimetre of the drawing (0.57 deg, 5 mm a
    # standard deviation): the camera is aimed so that it sees the bed's whole tray,
    # which the cell checks at its first look (at 1.7 deg the commissioning guide's
    # calibrated camera saw the bed only to x 0.70 m).
    T[:3, :3] = T[:3, :3] @ Rotation.from_rotvec(rng.normal(0.0, 0.01, 3)).as_matrix()
    T[:3, 3] += rng.normal(0.0, 0.005, 3)
    return T


def default_T_flange_board(board: Checkerboard) -> FloatArray:
    """Board on the flange face: facing out along flange z, centre 12 mm off the axis."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("x", np.pi).as_matrix()  # board z (into it) = −flange z
    T[:3, 3] = np.array([0.012, 0.0, 0.008]) - T[:3, :3] @ board.centre_m()
    return T


@dataclass(frozen=True)
class SimCalibrationViews:
    """Rendered calibration views and what the robot reported for each."""

    images: tuple[NDArray[np.uint8], ...]
    T_base_flange: tuple[FloatArray, ...]  # as reported (FK of measured joints)
    T_base_cam_true: FloatArray
    T_flange_board_true: FloatArray
    intrinsics_true: CameraIntrinsics


def render_calibration_views(
    n_views: int = 18,
    seed: int = 0,
    intr: CameraIntrinsics | None = None,
    board: Checkerboard | None = None,
    joint_noise_rad: float = 2e-5,
) -> SimCalibrationViews:
    """``n_views`` reachable AUBO i5 flange poses showing the board to the camera, rendered."""
    from drivers.sim.camera import intrinsics_for
    from planning.kinematics import AUBO_I5

    intr = intr or intrinsics_for(640, 480)
    board = board or Checkerboard()
    rng = np.random.default_rng([seed, 23])
    T_bc = tool_cell_camera_truth(seed)
    T_fb = default_T_flange_board(board)
    images: list[NDArray[np.uint8]] = []
    flanges: list[FloatArray] = []
    for _ in range(200 * n_views):
        if len(images) == n_views:
            break
        T_cb = np.eye(4)
        spin = Rotation.from_euler("z", rng.uniform(-0.6, 0.6))
        tilt = Rotation.from_rotvec(np.append(rng.normal(0.0, 0.35, 2), 0.0))
        T_cb[:3, :3] = (tilt * spin).as_matrix()
        centre = np.array(
            [rng.uniform(-0.12, 0.12), rng.uniform(-0.09, 0.09), rng.uniform(0.38, 0.62)]
        )
        T_cb[:3, 3] = centre - T_cb[:3, :3] @ board.centre_m()
        if not board_visible(board, T_cb, intr, margin_px=15.0):
            continue
        T_base_flange = T_bc @ T_cb @ invert_T(T_fb)
        ik = AUBO_I5.ik(T_base_flange, AUBO_I5.home_rad)
        if not ik.ok:
            continue
        q = ik.best_rad + rng.normal(0.0, joint_noise_rad, 6)
        T_true = np.asarray(AUBO_I5.fk(q))  # where the arm is (noise = joint errors) ...
        T_cb_true = invert_T(T_bc) @ T_true @ T_fb
        images.append(render_checkerboard(board, intr, T_cb_true, rng))
        flanges.append(np.asarray(AUBO_I5.fk(ik.best_rad)))  # ... and what it reports
    if len(images) < n_views:
        raise RuntimeError(f"only {len(images)} reachable views found")
    return SimCalibrationViews(tuple(images), tuple(flanges), T_bc, T_fb, intr)


def calibrate_sim_cell(
    n_views: int = 18, seed: int = 0
) -> tuple[CellCalibration, SimCalibrationViews]:
    """Render the views and calibrate the tool-cell camera from them."""
    views = render_calibration_views(n_views, seed)
    cal = calibrate_cell(views.images, views.T_base_flange, Checkerboard())
    return cal, views


def calibration_errors(cal: CellCalibration, views: SimCalibrationViews) -> dict[str, float]:
    """Errors of a calibration against the simulation's truth."""
    k, t = cal.intrinsics, views.intrinsics_true
    dT = invert_T(views.T_base_cam_true) @ np.asarray(cal.T_base_cam)
    return {
        "fx_rel_err": abs(k.fx_px - t.fx_px) / t.fx_px,
        "fy_rel_err": abs(k.fy_px - t.fy_px) / t.fy_px,
        "cx_err_px": abs(k.cx_px - t.cx_px),
        "cy_err_px": abs(k.cy_px - t.cy_px),
        "T_base_cam_translation_err_m": float(np.linalg.norm(dT[:3, 3])),
        "T_base_cam_rotation_err_deg": float(np.degrees(rotation_angle_rad(np.eye(3), dT[:3, :3]))),
        "reprojection_error_px": cal.reprojection_error_px,
        "chain_reprojection_error_px": (
            cal.hand_eye.chain_reprojection_error_px if cal.hand_eye is not None else float("nan")
        ),
    }


# --- localisation -------------------------------------------------------------------------
