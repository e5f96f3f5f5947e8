"""``cellctl calibrate intrinsics|handeye``: calibrate a cell's camera from board views.

Input is a *views directory* — what an integrator captures on the real cell:

- ``view_00.png``, ``view_01.png``, … grey or colour images of the checkerboard;
- ``poses.json``: the flange pose ``T_base_flange`` (4 × 4 rows, metres) the robot
  reported for each view, as ``{"view_00.png": [[...], ...], ...}`` (or a list in view
  order). Only ``handeye`` needs it.

``intrinsics`` runs Zhang's method (``perception.calibration.calibrate_intrinsics``) on
every view where the board is found and writes K, distortion and the RMS reprojection
error; ``T_base_cam`` is kept. ``handeye`` keeps K and distortion from the calibration
file and solves the eye-to-hand chain with the board on the flange
(``calibrate_eye_to_hand``, OpenCV's hand-eye solver refined over the chain's
reprojection error) for ``T_base_cam``. Both rewrite the cell's calibration file (the
included TOML that holds ``[calibration]``, or ``--out``) atomically, keeping its other
keys and sub-tables (``[calibration.board]``, ``[calibration.procedure]``).

With ``--sim`` the views are rendered first (``perception.synth_calibration``: AUBO i5
flange poses, the tool-cell camera) into a views directory, with the simulation's truth
beside them, and then the *same* directory code runs; the result is
compared with the truth.

Config (all optional, defaults = paper 001's board)::

    [calibration.board]      # squares_x = 10, squares_y = 7, square_m = 0.025, margin_m = 0.02
    [calibration.procedure]  # min_views = 15, fix_k3 = true, zero_tangential = false,
                             # hand_eye_method = "park", refine = true, sim_views = 18
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import ConfigError, PerceptionError
from controller.config import CellConfig
from controller.config_loader import load_dataclass, read_toml
from perception.calibration import (
    CellCalibration,
    Checkerboard,
    HandEyeConfig,
    IntrinsicsConfig,
    calibrate_eye_to_hand,
    calibrate_intrinsics,
    detect_corners,
    read_calibration_toml,
    write_calibration_toml,
)

log = structlog.get_logger()

FloatArray = NDArray[np.float64]
Action = Literal["intrinsics", "handeye"]
POSES_FILE = "poses.json"
SIM_TRUTH_FILE = "sim_truth.json"
_VIEW_RE = re.compile(r"^view_(\d+)\.png$")
_MAX_REACH_M = 5.0  # a flange farther than this from the base is a unit mistake
_HAND_EYE_METHODS = {
    "park": cv2.CALIB_HAND_EYE_PARK,
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
# Keys ``write_calibration_toml`` writes itself; everything else in the table is carried.
_WRITTEN = frozenset(
    (
        "camera",
        "width_px",
        "height_px",
        "fx_px",
        "fy_px",
        "cx_px",
        "cy_px",
        "distortion",
        "T_base_cam",
        "reprojection_error_px",
    )
)


# --- config -------------------------------------------------------------------------------


@dataclass(frozen=True)
class BoardSection:
    """``[calibration.board]``: squares across and down (one odd, one even), sizes in m."""

    squares_x: int = field(default=10, metadata={"min": 3, "max": 60})
    squares_y: int = field(default=7, metadata={"min": 3, "max": 60})
    square_m: float = field(default=0.025, metadata={"gt": 0.0, "max": 0.5, "unit": "m"})
    margin_m: float = field(default=0.02, metadata={"min": 0.0, "max": 0.5, "unit": "m"})

    def __post_init__(self) -> None:
        if (self.squares_x + self.squares_y) % 2 == 0:
            raise ValueError("squares_x and squares_y: one odd and one even (unique orientation)")


@dataclass(frozen=True)
class ProcedureSection:
    """``[calibration.procedure]``: how many views, which terms, which hand-eye solver."""

    min_views: int = field(default=15, metadata={"min": 15, "max": 1000})
    fix_k3: bool = True
    zero_tangential: bool = False
    hand_eye_method: Literal["park", "tsai", "horaud", "andreff", "daniilidis"] = "park"
    refine: bool = True
    sim_views: int = field(default=18, metadata={"min": 15, "max": 200})


@dataclass(frozen=True)
class CalibrationSetup:
    """What calibrating this cell needs from its config: board, procedure, target file."""

    board: Checkerboard
    procedure: ProcedureSection
    file: Path  # the calibration TOML the [calibration] table came from
    table: Mapping[str, Any]  # its raw [calibration] table, carried into the rewrite

    @property
    def intrinsics_config(self) -> IntrinsicsConfig:
        """Zhang's options."""
        p = self.procedure
        return IntrinsicsConfig(p.min_views, p.fix_k3, p.zero_tangential)

    @property
    def hand_eye_config(self) -> HandEyeConfig:
        """Hand-eye options."""
        return HandEyeConfig(
            _HAND_EYE_METHODS[self.procedure.hand_eye_method], self.procedure.refine
        )


def _sub(table: Mapping[str, Any], file: str, key: str) -> Mapping[str, Any]:
    sub = table.get(key, {})
    if not isinstance(sub, dict):
        raise ConfigError(file, f"calibration.{key}", "expected a table")
    return sub


def calibration_setup(cfg: CellConfig) -> CalibrationSetup:
    """Board, procedure and calibration file of ``cfg``; ``ConfigError`` when unusable."""
    sec = cfg.section("calibration")
    if sec is None:
        raise ConfigError(
            cfg.source_file,
            "calibration",
            "a [calibration] table (include calibration/<cell>.toml)",
        )
    b = load_dataclass(
        BoardSection, _sub(sec.data, sec.file, "board"), sec.file, "calibration.board"
    )
    try:
        board = Checkerboard(b.squares_x, b.squares_y, b.square_m, b.margin_m)
    except PerceptionError as exc:
        raise ConfigError(sec.file, "calibration.board", str(exc)) from None
    proc = load_dataclass(
        ProcedureSection,
        _sub(sec.data, sec.file, "procedure"),
        sec.file,
        "calibration.procedure",
    )
    return CalibrationSetup(board, proc, Path(sec.file), sec.data)


def _check_target(path: Path, source_file: str) -> None:
    """Refuse to overwrite a file that holds more than the calibration table."""
    if path.resolve() == Path(source_file).resolve():
        raise ConfigError(
            source_file,
            "calibration",
            "lives in the cell file itself; move it to an included calibration/*.toml "
            "(the file `cellctl calibrate` rewrites) or pass --out",
        )
    if path.exists():
        other = sorted(k for k in read_toml(path) if k != "calibration")
        if other:
            raise ConfigError(
                str(path), other[0], "a calibration file holds only [calibration]; not rewriting it"
            )


# --- views directory -----------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationViews:
    """Board images of one views directory and, when given, the flange pose of each."""

    directory: Path
    names: tuple[str, ...]
    images: tuple[NDArray[np.uint8], ...]
    T_base_flange: tuple[FloatArray, ...] | None

    @property
    def image_size_px(self) -> tuple[int, int]:
        """(width, height) shared by every image."""
        h, w = self.images[0].shape[:2]
        return (int(w), int(h))


def _pose(value: Any, file: str, key: str) -> FloatArray:
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(file, key, "4 rows of 4 numbers (T_base_flange, metres)") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ConfigError(file, key, "4 rows of 4 numbers (T_base_flange, metres)")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise ConfigError(file, key, "a homogeneous transform: last row [0, 0, 0, 1]")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) <= 0:
        raise ConfigError(file, key, "a rotation in the upper 3x3 (orthonormal, det +1)")
    reach = float(np.linalg.norm(T[:3, 3]))
    if reach > _MAX_REACH_M:
        raise ConfigError(file, key, f"translation in metres; got {reach:.1f} (millimetres?)")
    return T


def _read_poses(path: Path, names: Sequence[str]) -> tuple[FloatArray, ...]:
    if not path.is_file():
        raise ConfigError(str(path), "", "file not found (the flange pose of every view)")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(str(path), "", f"not readable JSON ({exc})") from None
    if isinstance(data, list):
        if len(data) != len(names):
            raise ConfigError(str(path), "", f"{len(names)} poses, one per view; got {len(data)}")
        return tuple(_pose(v, str(path), n) for v, n in zip(data, names, strict=True))
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", "an object {view file name: 4x4 T_base_flange}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ConfigError(str(path), missing[0], "a 4x4 T_base_flange for every view image")
    return tuple(_pose(data[n], str(path), n) for n in names)


def read_views_dir(
    directory: Path, min_views: int, need_poses: bool, max_views: int | None = None
) -> CalibrationViews:
    """Read ``view_XX.png`` (and ``poses.json``) of ``directory``; ``ConfigError`` if unusable."""
    if not directory.is_dir():
        raise ConfigError(str(directory), "--views-dir", "a directory of view_XX.png images")
    found = sorted(
        (int(m.group(1)), p.name)
        for p in directory.iterdir()
        if (m := _VIEW_RE.match(p.name)) is not None and p.is_file()
    )
    names = [n for _, n in found][: max_views if max_views is not None else None]
    if len(names) < min_views:
        raise ConfigError(
            str(directory),
            "--views-dir",
            f"at least {min_views} views view_XX.png for Zhang's method, found {len(names)}",
        )
    images: list[NDArray[np.uint8]] = []
    for n in names:
        img = cv2.imread(str(directory / n), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ConfigError(str(directory / n), "", "not a readable PNG image")
        if images and img.shape != images[0].shape:
            raise ConfigError(
                str(directory / n),
                "",
                f"image size {img.shape[::-1]}, others {images[0].shape[::-1]}",
            )
        images.append(np.asarray(img, dtype=np.uint8))
    poses = _read_poses(directory / POSES_FILE, names) if need_poses else None
    log.info("calibration_views_read", directory=str(directory), n_views=len(names))
    return CalibrationViews(directory, tuple(names), tuple(images), poses)


def write_views_dir(
    directory: Path, images: Sequence[NDArray[np.uint8]], T_base_flange: Sequence[FloatArray]
) -> None:
    """Write images and flange poses in the views-directory format."""
    directory.mkdir(parents=True, exist_ok=True)
    poses: dict[str, list[list[float]]] = {}
    for i, (img, T) in enumerate(zip(images, T_base_flange, strict=True)):
        name = f"view_{i:02d}.png"
        if not cv2.imwrite(str(directory / name), img):
            raise PerceptionError(f"{directory / name}: cannot write image")
        poses[name] = np.asarray(T, dtype=np.float64).tolist()
    (directory / POSES_FILE).write_text(json.dumps(poses, indent=1), encoding="utf-8")


# --- calibrating ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationResult:
    """What one ``cellctl calibrate`` run found and wrote."""

    action: Action
    calibration: CellCalibration  # as written
    out_file: Path
    views_dir: Path
    n_views: int
    n_detected: int
    reprojection_error_px: float  # Zhang RMS (intrinsics) or the chain's RMS (hand-eye)
    extra_keys: Mapping[str, float]
    truth_errors: Mapping[str, float] | None = None  # --sim only
    intrinsics_nominal: bool = False  # hand-eye ran on never-calibrated K (RMS 0 in the file)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        k = self.calibration.intrinsics
        return {
            "action": self.action,
            "out_file": str(self.out_file),
            "views_dir": str(self.views_dir),
            "n_views": self.n_views,
            "n_detected": self.n_detected,
            "K": k.K.tolist(),
            "distortion": list(k.distortion),
            "T_base_cam": np.asarray(self.calibration.T_base_cam).tolist(),
            "reprojection_error_px": self.reprojection_error_px,
            "truth_errors": dict(self.truth_errors) if self.truth_errors is not None else None,
        }


def _detect(views: CalibrationViews, board: Checkerboard) -> tuple[list[FloatArray], list[int]]:
    corners, kept = [], []
    for i, img in enumerate(views.images):
        c = detect_corners(img, board)
        if c is not None:
            corners.append(c)
            kept.append(i)
    log.info("calibration_views_detected", n_images=len(views.images), n_detected=len(corners))
    return corners, kept


def calibrate_views(
    action: Action, views: CalibrationViews, setup: CalibrationSetup, previous: CellCalibration
) -> tuple[CellCalibration, float, int, dict[str, float]]:
    """Run one action on ``views``: (calibration to write, RMS px, views used, extra keys)."""
    corners, kept = _detect(views, setup.board)
    need = setup.procedure.min_views
    if len(corners) < need:
        raise PerceptionError(
            f"{views.directory}: board ({setup.board.squares_x}x{setup.board.squares_y} squares) "
            f"found in {len(corners)} of {len(views.images)} views; {action} needs {need}"
        )
    if action == "intrinsics":
        intr = calibrate_intrinsics(
            corners, setup.board, views.image_size_px, setup.intrinsics_config, previous.camera
        )
        cal = replace(
            previous, intrinsics=intr.intrinsics, reprojection_error_px=intr.reprojection_error_px
        )
        return cal, intr.reprojection_error_px, len(corners), {}
    k = previous.intrinsics
    if (k.width_px, k.height_px) != views.image_size_px:
        raise PerceptionError(
            f"{views.directory}: images are {views.image_size_px[0]}x{views.image_size_px[1]}, "
            f"the intrinsics are for {k.width_px}x{k.height_px}; run `calibrate intrinsics` first"
        )
    assert views.T_base_flange is not None  # read with need_poses for hand-eye
    flanges = [views.T_base_flange[i] for i in kept]
    he = calibrate_eye_to_hand(flanges, corners, setup.board, k, setup.hand_eye_config)
    cal = CellCalibration(previous.camera, k, he.T_base_cam, previous.reprojection_error_px, he)
    extra = {
        "hand_eye_reprojection_error_px": he.chain_reprojection_error_px,
        "hand_eye_views": he.n_views,
        "hand_eye_residual_translation_m": he.residual_translation_m,
    }
    return cal, he.chain_reprojection_error_px, len(corners), extra


# --- writing -------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError("calibration", "", f"cannot carry value {v!r} into the rewrite")


def _toml_tables(prefix: str, table: Mapping[str, Any]) -> str:
    keys = [f"{k} = {_toml_value(v)}\n" for k, v in table.items() if not isinstance(v, dict)]
    out = f"\n[{prefix}]\n" + "".join(keys) if keys else ""
    for k, v in table.items():
        if isinstance(v, dict):
            out += _toml_tables(f"{prefix}.{k}", v)
    return out


def write_calibration(
    path: Path,
    cal: CellCalibration,
    carried: Mapping[str, Any],
    extra: Mapping[str, float],
    drop: Sequence[str] = (),
) -> None:
    """Write ``cal`` plus the carried keys and sub-tables, atomically; re-read to check."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write_calibration_toml(tmp, cal)
        keep = {k: v for k, v in carried.items() if k not in _WRITTEN and k not in drop}
        keep.update(extra)
        scalars = {k: v for k, v in keep.items() if not isinstance(v, dict)}
        text = tmp.read_text(encoding="utf-8")
        text += "".join(f"{k} = {_toml_value(v)}\n" for k, v in scalars.items())
        for k, v in keep.items():
            if isinstance(v, dict):
                text += _toml_tables(f"calibration.{k}", v)
        tomllib.loads(text)
        tmp.write_text(text, encoding="utf-8")
        read_calibration_toml(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


# --- the command ---------------------------------------------------------------------------


def _render_sim_views(
    cfg: CellConfig,
    setup: CalibrationSetup,
    previous: CellCalibration,
    n: int,
    seed: int,
    out: Path,
) -> Any:
    from perception.synth_calibration import render_calibration_views, sim_intrinsics

    if cfg.cell.kind != "tools":
        raise ConfigError(
            cfg.source_file,
            "cell.kind",
            "--sim renders the tool cell (AUBO i5 carrying the board); "
            "calibrate this cell from --views-dir",
        )
    intr = sim_intrinsics(previous.intrinsics.width_px, previous.intrinsics.height_px)
    try:
        views = render_calibration_views(n, seed, intr=intr, board=setup.board)
    except RuntimeError as exc:
        raise PerceptionError(f"simulated calibration views: {exc}") from None
    write_views_dir(out, views.images, views.T_base_flange)
    t = views.intrinsics_true
    truth = {
        "T_base_cam": np.asarray(views.T_base_cam_true).tolist(),
        "T_flange_board": np.asarray(views.T_flange_board_true).tolist(),
        "K": t.K.tolist(),
        "distortion": list(t.distortion),
        "seed": seed,
    }
    (out / SIM_TRUTH_FILE).write_text(json.dumps(truth, indent=1), encoding="utf-8")
    log.info("calibration_views_rendered", directory=str(out), n_views=n, seed=seed)
    return views


def _truth_errors(action: Action, cal: CellCalibration, sim_views: Any) -> dict[str, float]:
    from perception.synth_calibration import calibration_errors

    errs = calibration_errors(cal, sim_views)
    intr_keys = ("fx_rel_err", "fy_rel_err", "cx_err_px", "cy_err_px")
    if action == "intrinsics":
        return {k: errs[k] for k in intr_keys}
    he = ("T_base_cam_translation_err_m", "T_base_cam_rotation_err_deg")
    return {k: errs[k] for k in (*he, *intr_keys)}


def calibrate_main(
    cfg: CellConfig,
    action: Action,
    *,
    sim: bool = False,
    views_dir: Path | None = None,
    n_views: int | None = None,
    out: Path | None = None,
    seed: int = 0,
) -> CalibrationResult:
    """``cellctl calibrate``: read (or, with ``sim``, render) views, calibrate, write."""
    setup = calibration_setup(cfg)
    target = out or setup.file
    _check_target(target, cfg.source_file)
    previous = read_calibration_toml(setup.file)
    if n_views is not None and n_views < setup.procedure.min_views:
        raise ConfigError(
            setup.file.as_posix(), "--views", f"at least {setup.procedure.min_views}, got {n_views}"
        )
    sim_views = None
    if sim:
        views_dir = views_dir or cfg.run.run_dir / "calibration_views"
        n = n_views or setup.procedure.sim_views
        sim_views = _render_sim_views(cfg, setup, previous, n, seed, views_dir)
    elif views_dir is None:
        raise ConfigError(cfg.source_file, "--views-dir", "a views directory (or --sim)")
    nominal = action == "handeye" and previous.reprojection_error_px == 0.0
    if nominal:
        log.warning("calibration_intrinsics_nominal", file=str(setup.file))
    views = read_views_dir(views_dir, setup.procedure.min_views, action == "handeye", n_views)
    cal, rms, n_used, extra = calibrate_views(action, views, setup, previous)
    # New intrinsics make the stored hand-eye statistics stale (T_base_cam is kept).
    drop = () if action == "handeye" else tuple(k for k in setup.table if k.startswith("hand_eye_"))
    write_calibration(target, cal, setup.table, extra, drop)
    truth = _truth_errors(action, cal, sim_views) if sim_views is not None else None
    log.info(
        "camera_calibrated",
        action=action,
        file=str(target),
        n_views=len(views.images),
        n_detected=n_used,
        reprojection_error_px=rms,
    )
    return CalibrationResult(
        action, cal, target, views.directory, len(views.images), n_used, rms, extra, truth, nominal
    )


def format_calibration(r: CalibrationResult) -> str:
    """Human-readable result: K, distortion, T_base_cam, RMS, and the truth under --sim."""
    k = r.calibration.intrinsics

    def rows(M: FloatArray, fmt: str) -> list[str]:
        return ["  [" + ", ".join(format(v, fmt) for v in row) + "]" for row in np.asarray(M)]

    what = "Zhang intrinsics" if r.action == "intrinsics" else "eye-to-hand T_base_cam"
    lines = [
        f"{what} from {r.n_detected}/{r.n_views} views in {r.views_dir}",
        "K (px):",
        *rows(k.K, "10.3f"),
        "distortion (k1 k2 p1 p2 k3): " + " ".join(f"{v:.6g}" for v in k.distortion),
        "T_base_cam (m):" + ("" if r.action == "handeye" else " (kept)"),
        *rows(np.asarray(r.calibration.T_base_cam), "9.5f"),
        f"reprojection error: {r.reprojection_error_px:.4f} px RMS"
        + (" (through the whole chain)" if r.action == "handeye" else ""),
        f"written: {r.out_file}",
    ]
    if r.action == "intrinsics":
        lines.append("note: T_base_cam depends on K; run `cellctl calibrate handeye` next")
    if r.intrinsics_nominal:
        lines.append("note: K is nominal (never calibrated); run `cellctl calibrate intrinsics`")
    if r.truth_errors is not None:
        e = r.truth_errors
        parts = [
            f"fx {e['fx_rel_err'] * 100:.3f} %",
            f"fy {e['fy_rel_err'] * 100:.3f} %",
            f"cx {e['cx_err_px']:.2f} px",
            f"cy {e['cy_err_px']:.2f} px",
        ]
        if "T_base_cam_translation_err_m" in e:
            parts.append(
                f"T_base_cam {e['T_base_cam_translation_err_m'] * 1e3:.3f} mm / "
                f"{e['T_base_cam_rotation_err_deg']:.4f} deg"
            )
        lines.append("against the sim's truth: " + "  ".join(parts))
    return "\n".join(lines)
