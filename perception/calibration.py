"""Camera calibration: Zhang's method for K and distortion, eye-to-hand for ``T_base_cam``.

Board (paper 001 §3.2.1): a 10 × 7-square checkerboard, i.e. **9 × 6 inner corners**,
square size from config (default 25 mm). Board frame: origin at the first inner corner,
x along the 9-corner rows, y along the 6-corner columns, z = x × y (into the board, away
from a camera that sees x right and y down). A 10 × 7 board is not symmetric under a
half turn (its corner squares differ in colour), so ``detect_corners`` reads the colour
of the first cell and reverses OpenCV's order when the detector started at the far end:
every view then uses the same board frame, which hand-eye needs.

Eye-to-hand (camera fixed, board on the flange): the chain
``T_flange_board = T_flange_base_i @ T_base_cam @ T_cam_board_i`` is the same for every
view ``i``. That is OpenCV's eye-in-hand equation with the base and the gripper swapped,
so ``cv2.calibrateHandEye`` is fed ``T_flange_base_i = inv(T_base_flange_i)`` as
"gripper→base" and ``T_cam_board_i`` (from ``solvePnP`` with the calibrated intrinsics) as
"target→camera"; what it returns as "camera→gripper" is then ``T_base_cam``. The closed
form is optionally refined by least squares over the reprojection error of every corner
through the whole chain (``T_base_cam`` and ``T_flange_board`` as 12 unknowns).

``render_checkerboard`` draws what a camera sees of the board at a pose (projected squares,
4× supersampled for anti-aliasing, mild blur and noise), so the whole path runs in tests.
``write_calibration_toml`` writes the format of ``config/calibration/*.toml``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import structlog
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from common.errors import ConfigError, PerceptionError
from drivers.base import CameraIntrinsics
from perception.geometry import FloatArray, invert_T, readonly, transform_points

log = structlog.get_logger()

_SUPERSAMPLE = 4


@dataclass(frozen=True)
class Checkerboard:
    """A checkerboard: squares across and down, square size, white margin around."""

    squares_x: int = 10
    squares_y: int = 7
    square_m: float = 0.025
    margin_m: float = 0.02

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3 or self.square_m <= 0:
            raise PerceptionError(f"invalid checkerboard {self}")
        if (self.squares_x + self.squares_y) % 2 == 0:
            raise PerceptionError("use one odd and one even square count (unique orientation)")

    @property
    def inner_corners(self) -> tuple[int, int]:
        """(columns, rows) of inner corners, as OpenCV's ``patternSize``."""
        return (self.squares_x - 1, self.squares_y - 1)

    def object_points(self) -> FloatArray:
        """Inner corners (N, 3) in the board frame, in detection order."""
        nx, ny = self.inner_corners
        jj, ii = np.mgrid[0:ny, 0:nx]
        return np.column_stack(
            [ii.ravel() * self.square_m, jj.ravel() * self.square_m, np.zeros(nx * ny)]
        )

    def centre_m(self) -> FloatArray:
        """Centre of the inner-corner grid in the board frame."""
        nx, ny = self.inner_corners
        return np.array([(nx - 1) * self.square_m / 2, (ny - 1) * self.square_m / 2, 0.0])

    def first_cell_dark(self) -> bool:
        """Whether the cell between inner corners 0, 1, nx, nx+1 is black."""
        return True  # board square (1, 1); square (0, 0) is black and (1, 1) too


# --- rendering ----------------------------------------------------------------------------


@dataclass(frozen=True)
class RenderConfig:
    """Look of a rendered board view (grey levels 0–255)."""

    background: float = 90.0
    white: float = 215.0
    black: float = 35.0
    gain_jitter: float = 0.12  # relative brightness change per view
    blur_sigma_px: float = 0.6
    noise_std: float = 2.0
    edge_segments: int = 8  # per square edge, so distortion bends the edges


def _project(p_cam: FloatArray, intr: CameraIntrinsics) -> FloatArray:
    d = np.zeros(5)
    d[: len(intr.distortion)] = intr.distortion[:5]
    uv, _ = cv2.projectPoints(p_cam.reshape(-1, 3), np.zeros(3), np.zeros(3), intr.K, d)
    return np.asarray(uv, dtype=np.float64).reshape(-1, 2)


def _polygon(
    corners_b: FloatArray, T_cam_board: FloatArray, intr: CameraIntrinsics, n_seg: int
) -> NDArray[np.int32]:
    """A board-frame quad (4, 3) as an image polygon, edges subdivided, fixed-point."""
    t = np.linspace(0.0, 1.0, n_seg, endpoint=False)[:, None]
    pts = np.vstack(
        [a + t * (b - a) for a, b in zip(corners_b, np.roll(corners_b, -1, 0), strict=True)]
    )
    uv = _project(transform_points(T_cam_board, pts), intr)
    # Pixel centres: full-resolution u maps to (u + 0.5)·S − 0.5 in the supersampled image.
    out: NDArray[np.int32] = np.round(((uv + 0.5) * _SUPERSAMPLE - 0.5) * 16.0).astype(np.int32)
    return out


def board_visible(
    board: Checkerboard, T_cam_board: FloatArray, intr: CameraIntrinsics, margin_px: float = 10.0
) -> bool:
    """Whether the whole board faces the camera and its corners lie in the image."""
    T = np.asarray(T_cam_board, dtype=np.float64)
    p = transform_points(T, board.object_points())
    if np.any(p[:, 2] <= 0.05):
        return False
    n_cam = T[:3, 2]  # board z points into the board: away from a camera that sees it
    if float(n_cam @ (p.mean(axis=0))) <= 0.0:
        return False
    uv = _project(p, intr)
    return bool(
        np.all(uv >= margin_px)
        and np.all(uv[:, 0] <= intr.width_px - 1 - margin_px)
        and np.all(uv[:, 1] <= intr.height_px - 1 - margin_px)
    )


def render_checkerboard(
    board: Checkerboard,
    intr: CameraIntrinsics,
    T_cam_board: FloatArray,
    rng: np.random.Generator,
    cfg: RenderConfig | None = None,
) -> NDArray[np.uint8]:
    """Grey image (H, W) of the board at ``T_cam_board`` seen through ``intr``."""
    cfg = cfg or RenderConfig()
    T = np.asarray(T_cam_board, dtype=np.float64)
    if np.any(transform_points(T, board.object_points())[:, 2] <= 0.0):
        raise PerceptionError("board is behind the camera")
    S = _SUPERSAMPLE
    W, H = intr.width_px * S, intr.height_px * S
    gain = 1.0 + rng.uniform(-cfg.gain_jitter, cfg.gain_jitter)
    yy = np.linspace(-0.5, 0.5, H, dtype=np.float32)[:, None]
    img = np.full((H, W), cfg.background, dtype=np.float32) * (1.0 + 0.2 * yy)
    s, m = board.square_m, board.margin_m
    # Board frame: inner corner 0 at the origin, so squares start at -s.
    x0, y0 = -s - m, -s - m
    x1, y1 = (board.squares_x - 1) * s + m, (board.squares_y - 1) * s + m
    plate = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=np.float64)
    shade = float(np.clip(abs(T[2, 2]), 0.3, 1.0))  # darker when tilted from the view
    cv2.fillPoly(img, [_polygon(plate, T, intr, cfg.edge_segments)], cfg.white * shade, 8, 4)
    for j in range(board.squares_y):
        for i in range(board.squares_x):
            if (i + j) % 2:
                continue
            a, b = (i - 1) * s, (j - 1) * s
            quad = np.array([[a, b, 0], [a + s, b, 0], [a + s, b + s, 0], [a, b + s, 0]])
            cv2.fillPoly(img, [_polygon(quad, T, intr, cfg.edge_segments)], cfg.black, 8, 4)
    small = cv2.resize(img, (intr.width_px, intr.height_px), interpolation=cv2.INTER_AREA)
    if cfg.blur_sigma_px > 0:
        small = cv2.GaussianBlur(small, (0, 0), cfg.blur_sigma_px)
    small = np.asarray(small, dtype=np.float32) * np.float32(gain)
    small = small + rng.normal(0.0, cfg.noise_std, small.shape).astype(np.float32)
    out: NDArray[np.uint8] = np.clip(small + 0.5, 0, 255).astype(np.uint8)
    return out


# --- detection ----------------------------------------------------------------------------


def detect_corners(image: NDArray[np.uint8], board: Checkerboard) -> FloatArray | None:
    """Sub-pixel inner corners (N, 2) in board order, or None when the board is not found."""
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, c = cv2.findChessboardCorners(g, board.inner_corners, None, flags)
    if not found:
        return None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    c = cv2.cornerSubPix(g, c.astype(np.float32), (5, 5), (-1, -1), crit)
    uv = c.reshape(-1, 2).astype(np.float64)
    nx, ny = board.inner_corners
    grid = uv.reshape(ny, nx, 2)

    def cell_level(r: int, col: int) -> float:
        q = grid[r : r + 2, col : col + 2].reshape(-1, 2).mean(axis=0)
        x, y = round(float(q[0])), round(float(q[1]))
        return float(g[max(y - 1, 0) : y + 2, max(x - 1, 0) : x + 2].mean())

    first_dark = cell_level(0, 0) < cell_level(0, 1)
    if first_dark != board.first_cell_dark():
        uv = uv[::-1].copy()  # the detector started at the opposite corner
    return uv


# --- intrinsics (Zhang) -------------------------------------------------------------------


@dataclass(frozen=True)
class IntrinsicsCalibration:
    """Result of Zhang's method: intrinsics, RMS reprojection error, board poses per view."""

    intrinsics: CameraIntrinsics
    reprojection_error_px: float  # RMS over all corners (calibrateCamera)
    per_view_error_px: tuple[float, ...]
    T_cam_board: tuple[FloatArray, ...]
    n_views: int


@dataclass(frozen=True)
class IntrinsicsConfig:
    """Zhang's method options: how many views at least, which terms to fit."""

    min_views: int = 15
    fix_k3: bool = True  # k3 overfits with 15 views of a small board
    zero_tangential: bool = False


def _T_from_rt(rvec: ArrayLike, tvec: ArrayLike) -> FloatArray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return T


def calibrate_intrinsics(
    corners_px: Sequence[FloatArray],
    board: Checkerboard,
    image_size_px: tuple[int, int],
    cfg: IntrinsicsConfig | None = None,
    camera_name: str = "camera",
) -> IntrinsicsCalibration:
    """K and distortion from detected corners of ≥ ``min_views`` views (W, H image size)."""
    cfg = cfg or IntrinsicsConfig()
    if len(corners_px) < cfg.min_views:
        raise PerceptionError(f"{len(corners_px)} views; Zhang's method here needs {cfg.min_views}")
    obj = board.object_points().astype(np.float32)
    objs = [obj] * len(corners_px)
    imgs = [np.asarray(c, dtype=np.float32).reshape(-1, 1, 2) for c in corners_px]
    flags = (cv2.CALIB_FIX_K3 if cfg.fix_k3 else 0) | (
        cv2.CALIB_ZERO_TANGENT_DIST if cfg.zero_tangential else 0
    )
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        objs, imgs, image_size_px, None, None, flags=flags
    )
    per_view = []
    for o, im, r, t in zip(objs, imgs, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - im) ** 2, axis=2)))))
    d = tuple(float(x) for x in np.asarray(dist).ravel()[:5])
    intr = CameraIntrinsics(
        image_size_px[0],
        image_size_px[1],
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        d + (0.0,) * (5 - len(d)),
    )
    log.info(
        "intrinsics_calibrated",
        camera=camera_name,
        n_views=len(corners_px),
        reprojection_error_px=float(rms),
        fx_px=intr.fx_px,
        fy_px=intr.fy_px,
    )
    poses = tuple(readonly(_T_from_rt(r, t)) for r, t in zip(rvecs, tvecs, strict=True))
    return IntrinsicsCalibration(intr, float(rms), tuple(per_view), poses, len(corners_px))


def board_pose(corners_px: FloatArray, board: Checkerboard, intr: CameraIntrinsics) -> FloatArray:
    """``T_cam_board`` of one view by PnP with known intrinsics."""
    d = np.zeros(5)
    d[: len(intr.distortion)] = intr.distortion[:5]
    ok, r, t = cv2.solvePnP(
        board.object_points(),
        np.asarray(corners_px, dtype=np.float64).reshape(-1, 1, 2),
        intr.K,
        d,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise PerceptionError("solvePnP failed on a detected board")
    return _T_from_rt(r, t)


# --- eye-to-hand --------------------------------------------------------------------------


@dataclass(frozen=True)
class HandEyeConfig:
    """Closed-form method and whether to refine over the chain's reprojection error."""

    method: int = cv2.CALIB_HAND_EYE_PARK
    refine: bool = True


@dataclass(frozen=True)
class HandEyeCalibration:
    """Eye-to-hand result: ``T_base_cam``, the board on the flange, and residuals."""

    T_base_cam: FloatArray
    T_flange_board: FloatArray
    residual_translation_m: float  # RMS spread of the chain's board pose over the views
    residual_rotation_rad: float
    chain_reprojection_error_px: float  # RMS of corners through FK · T_flange_board
    n_views: int


def _project_rows(R: FloatArray) -> FloatArray:
    U, _, Vt = np.linalg.svd(R)
    out: FloatArray = U @ np.diag([1.0, 1.0, float(np.linalg.det(U @ Vt))]) @ Vt
    return out


def _chain_boards(
    T_base_flange: Sequence[FloatArray], T_cam_board: Sequence[FloatArray], T_base_cam: FloatArray
) -> list[FloatArray]:
    return [
        invert_T(Tf) @ T_base_cam @ Tc for Tf, Tc in zip(T_base_flange, T_cam_board, strict=True)
    ]


def _mean_pose(Ts: Sequence[FloatArray]) -> FloatArray:
    T = np.eye(4)
    T[:3, :3] = _project_rows(np.mean([t[:3, :3] for t in Ts], axis=0))
    T[:3, 3] = np.mean([t[:3, 3] for t in Ts], axis=0)
    return T


def _vec_to_T(x: FloatArray) -> FloatArray:
    return _T_from_rt(x[:3], x[3:6])


def _T_to_vec(T: FloatArray) -> FloatArray:
    return np.concatenate([cv2.Rodrigues(T[:3, :3])[0].ravel(), T[:3, 3]])


def calibrate_eye_to_hand(
    T_base_flange: Sequence[FloatArray],
    corners_px: Sequence[FloatArray],
    board: Checkerboard,
    intr: CameraIntrinsics,
    cfg: HandEyeConfig | None = None,
) -> HandEyeCalibration:
    """``T_base_cam`` of a fixed camera from flange poses and the board's corners per view."""
    cfg = cfg or HandEyeConfig()
    if len(T_base_flange) != len(corners_px) or len(corners_px) < 3:
        raise PerceptionError("hand-eye needs ≥ 3 views, one flange pose per view")
    T_cb = [board_pose(c, board, intr) for c in corners_px]
    T_fb_list = [invert_T(np.asarray(T, dtype=np.float64)) for T in T_base_flange]  # flange←base
    R_g2b = [T[:3, :3] for T in T_fb_list]  # fed as "gripper→base": the eye-to-hand swap
    t_g2b = [T[:3, 3].reshape(3, 1) for T in T_fb_list]
    R_t2c = [T[:3, :3] for T in T_cb]
    t_t2c = [T[:3, 3].reshape(3, 1) for T in T_cb]
    R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=cfg.method)
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3], T_base_cam[:3, 3] = R, np.asarray(t).reshape(3)
    T_flange_board = _mean_pose(_chain_boards(T_base_flange, T_cb, T_base_cam))

    obj = board.object_points()
    d = np.zeros(5)
    d[: len(intr.distortion)] = intr.distortion[:5]
    uv_all = np.vstack([np.asarray(c, dtype=np.float64).reshape(-1, 2) for c in corners_px])

    def predict(T_bc: FloatArray, T_fb: FloatArray) -> FloatArray:
        T_cb_inv = invert_T(T_bc)
        out = []
        for Tf in T_base_flange:
            p = transform_points(T_cb_inv @ np.asarray(Tf) @ T_fb, obj)
            uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), intr.K, d)
            out.append(uv.reshape(-1, 2))
        return np.vstack(out)

    if cfg.refine:
        x0 = np.concatenate([_T_to_vec(T_base_cam), _T_to_vec(T_flange_board)])
        sol = least_squares(
            lambda x: (predict(_vec_to_T(x[:6]), _vec_to_T(x[6:])) - uv_all).ravel(),
            x0,
            method="lm",
            x_scale="jac",
        )
        T_base_cam, T_flange_board = _vec_to_T(sol.x[:6]), _vec_to_T(sol.x[6:])
    err = predict(T_base_cam, T_flange_board) - uv_all
    chain_rms = float(np.sqrt(np.mean(np.sum(err**2, axis=1))))
    boards = _chain_boards(T_base_flange, T_cb, T_base_cam)
    dt = [np.linalg.norm(b[:3, 3] - T_flange_board[:3, 3]) for b in boards]
    dr = [
        np.arccos(np.clip((np.trace(b[:3, :3].T @ T_flange_board[:3, :3]) - 1) / 2, -1, 1))
        for b in boards
    ]
    res = HandEyeCalibration(
        T_base_cam=readonly(T_base_cam),
        T_flange_board=readonly(T_flange_board),
        residual_translation_m=float(np.sqrt(np.mean(np.square(dt)))),
        residual_rotation_rad=float(np.sqrt(np.mean(np.square(dr)))),
        chain_reprojection_error_px=chain_rms,
        n_views=len(corners_px),
    )
    log.info(
        "hand_eye_calibrated",
        n_views=res.n_views,
        residual_translation_m=res.residual_translation_m,
        residual_rotation_rad=res.residual_rotation_rad,
        chain_reprojection_error_px=chain_rms,
    )
    return res


# --- the whole cell -----------------------------------------------------------------------


@dataclass(frozen=True)
class CellCalibration:
    """Intrinsics and ``T_base_cam`` of one camera, as written to the calibration TOML."""

    camera: str
    intrinsics: CameraIntrinsics
    T_base_cam: FloatArray
    reprojection_error_px: float  # Zhang RMS of the intrinsics
    hand_eye: HandEyeCalibration | None = field(default=None, compare=False)


def calibrate_cell(
    images: Sequence[NDArray[np.uint8]],
    T_base_flange: Sequence[FloatArray],
    board: Checkerboard,
    camera: str = "d435i",
    intrinsics_cfg: IntrinsicsConfig | None = None,
    hand_eye_cfg: HandEyeConfig | None = None,
) -> CellCalibration:
    """Detect, calibrate K and distortion, then ``T_base_cam``; views without a board are
    dropped (with their flange poses)."""
    if len(images) != len(T_base_flange):
        raise PerceptionError("one flange pose per image")
    if not images:
        raise PerceptionError("no calibration images")
    H, W = images[0].shape[:2]
    kept_c, kept_T = [], []
    for img, T in zip(images, T_base_flange, strict=True):
        c = detect_corners(img, board)
        if c is not None:
            kept_c.append(c)
            kept_T.append(np.asarray(T, dtype=np.float64))
    log.info("calibration_views_detected", n_images=len(images), n_detected=len(kept_c))
    intr_cal = calibrate_intrinsics(kept_c, board, (W, H), intrinsics_cfg, camera)
    he = calibrate_eye_to_hand(kept_T, kept_c, board, intr_cal.intrinsics, hand_eye_cfg)
    return CellCalibration(
        camera, intr_cal.intrinsics, he.T_base_cam, intr_cal.reprojection_error_px, he
    )


def write_calibration_toml(path: str | Path, cal: CellCalibration) -> None:
    """Write ``cal`` in the format of ``config/calibration/tool_cell.toml``."""
    k = cal.intrinsics
    rows = ",\n".join(
        "  [" + ", ".join(f"{v:.9g}" for v in row) + "]" for row in np.asarray(cal.T_base_cam)
    )
    dist = ", ".join(f"{v:.9g}" for v in (tuple(k.distortion) + (0.0,) * 5)[:5])
    note = ""
    if cal.hand_eye is not None:
        he = cal.hand_eye
        note = (
            f"# hand-eye: {he.n_views} views, chain reprojection RMS "
            f"{he.chain_reprojection_error_px:.3f} px, board spread "
            f"{he.residual_translation_m * 1e3:.3f} mm / "
            f"{np.degrees(he.residual_rotation_rad):.4f} deg\n"
        )
    text = (
        "# Written by perception.calibration (Zhang intrinsics, eye-to-hand T_base_cam).\n"
        f"{note}[calibration]\n"
        f'camera = "{cal.camera}"\n'
        f"width_px = {k.width_px}\nheight_px = {k.height_px}\n"
        f"fx_px = {k.fx_px:.9g}\nfy_px = {k.fy_px:.9g}\n"
        f"cx_px = {k.cx_px:.9g}\ncy_px = {k.cy_px:.9g}\n"
        f"distortion = [{dist}]\n"
        f"T_base_cam = [\n{rows},\n]\n"
        f"reprojection_error_px = {cal.reprojection_error_px:.9g}\n"
    )
    Path(path).write_text(text, encoding="utf-8")
    log.info("calibration_written", path=str(path), camera=cal.camera)


def read_calibration_toml(path: str | Path) -> CellCalibration:
    """Read a calibration TOML; ``ConfigError`` naming the key on anything malformed."""
    p = str(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(p, "", f"a readable TOML file ({e})") from e
    c = data.get("calibration")
    if not isinstance(c, dict):
        raise ConfigError(p, "calibration", "a [calibration] table")

    def num(key: str) -> float:
        v = c.get(key)
        if not isinstance(v, int | float) or isinstance(v, bool) or not np.isfinite(v):
            raise ConfigError(p, f"calibration.{key}", "a finite number")
        return float(v)

    dist = c.get("distortion")
    if not isinstance(dist, list) or len(dist) != 5:
        raise ConfigError(p, "calibration.distortion", "5 numbers (k1, k2, p1, p2, k3)")
    T = np.asarray(c.get("T_base_cam"), dtype=object)
    try:
        T_f = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ConfigError(p, "calibration.T_base_cam", "4 rows of 4 numbers") from e
    if T_f.shape != (4, 4) or not np.allclose(T_f[3], [0, 0, 0, 1]):
        raise ConfigError(p, "calibration.T_base_cam", "4 rows of 4 numbers, last [0, 0, 0, 1]")
    R = T_f[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise ConfigError(p, "calibration.T_base_cam", "a rotation in the upper 3x3")
    w, h = num("width_px"), num("height_px")
    intr = CameraIntrinsics(
        int(w),
        int(h),
        num("fx_px"),
        num("fy_px"),
        num("cx_px"),
        num("cy_px"),
        tuple(float(x) for x in dist),
    )
    return CellCalibration(
        str(c.get("camera", "camera")), intr, readonly(T_f), num("reprojection_error_px")
    )
