"""Benchmarks of the 3-D geometry against simulated ground truth.

- ``bench_registration``: generated logs (``drivers.sim.logs.generate_log``) lie at random
  poses on a floor under the log-cell camera (2.2 m up, 1280 × 720); the simulated D435i
  (``drivers.sim.camera.SimCamera``, D435 depth noise and holes) renders them; the
  instance mask stands in for the segmentation; ``localize_log`` registers the scan.
  Reports rotation and translation errors (at the log's middle), how many fits were
  flagged, and how many picked the wrong end or turn (errors above 10°).
- ``bench_localize``: after a calibration of the simulated tool cell
  (``perception.synth_calibration.calibrate_sim_cell``: Zhang + eye-to-hand), 50
  box-shaped tool stand-ins at known poses are rendered by the simulated camera (true
  intrinsics and pose) and localised with the *calibrated* intrinsics and ``T_base_cam``
  (paper 001 §3.2.2: 1.03 mm mean Euclidean error, every component below 2.5 mm).

Run: ``python -m bench.geo``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from perception.geometry import FloatArray
from perception.localize import (
    BedConfig,
    LogLocalizerConfig,
    ToolLocalizerConfig,
    localize_log,
    localize_tool,
)
from perception.registration import ModelCloud, rotation_angle_rad
from perception.synth_calibration import calibrate_sim_cell, calibration_errors

_T_LOG_CAM = np.array(
    [[0.0, -1.0, 0.0, 1.60], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 2.20], [0.0, 0.0, 0.0, 1.0]]
)


@dataclass(frozen=True)
class _BoxDetection:
    class_name: str
    score: float
    box_xyxy_px: tuple[float, float, float, float]
    mask: NDArray[np.bool_] | None


def _bullet() -> Any:
    from common.quiet import import_pybullet

    pb = import_pybullet()
    from pybullet_utils import bullet_client

    return bullet_client.BulletClient(connection_mode=pb.DIRECT)


def _ground(c: Any, centre_xy: tuple[float, float]) -> int:
    from common.quiet import import_pybullet

    pb = import_pybullet()

    vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=[2.0, 2.0, 0.01], rgbaColor=[0.45] * 3 + [1])
    return int(c.createMultiBody(0, -1, vis, [centre_xy[0], centre_xy[1], -0.01]))


def _mean_norm(errs: list[FloatArray]) -> float:
    return float(np.linalg.norm(np.asarray(errs), axis=1).mean()) if errs else float("nan")


def _max_norm(errs: list[FloatArray]) -> float:
    return float(np.linalg.norm(np.asarray(errs), axis=1).max()) if errs else float("nan")


def bench_localize(n_points: int = 50, seed: int = 0, per_frame: int = 4) -> dict[str, float]:
    """Calibrate from rendered views, then localise ``n_points`` box targets; errors in m."""
    from common.quiet import import_pybullet

    pb = import_pybullet()

    from drivers.sim.camera import SimCamera, SimCameraConfig

    t0 = time.perf_counter()
    cal, views = calibrate_sim_cell(18, seed)
    t_cal = time.perf_counter() - t0
    rng = np.random.default_rng([seed, 31])
    T_true = views.T_base_cam_true
    c = _bullet()
    errs: list[FloatArray] = []
    yaw_errs: list[float] = []
    radial: list[float] = []  # xy error along the direction away from the camera's nadir
    n_flagged = 0
    bed_errs: list[FloatArray] = []
    bed_yaw_errs: list[float] = []
    on_bed = ToolLocalizerConfig(border_px=0, bed=BedConfig(bed_z_m=0.0))
    try:
        _ground(c, (0.45, 0.0))
        cfg = SimCameraConfig(
            width_px=640, height_px=480, T_base_cam=tuple(T_true.ravel()), seed=seed
        )
        while len(errs) + n_flagged < n_points:
            k = min(per_frame, n_points - len(errs) - n_flagged)
            bodies: dict[int, int] = {}
            truth: dict[int, tuple[FloatArray, float]] = {}
            placed: list[FloatArray] = []
            for _attempt in range(10_000):
                if len(truth) == k:
                    break
                size = np.array(
                    [rng.uniform(0.05, 0.16), rng.uniform(0.018, 0.045), rng.uniform(0.012, 0.035)]
                )
                xy = np.array([0.45, 0.0]) + rng.uniform([-0.17, -0.25], [0.17, 0.25])
                if any(np.linalg.norm(xy - p) < 0.17 for p in placed):
                    continue
                placed.append(xy)
                yaw = float(rng.uniform(-np.pi / 2, np.pi / 2))
                vis = c.createVisualShape(
                    pb.GEOM_BOX, halfExtents=(size / 2).tolist(), rgbaColor=[0.2, 0.25, 0.6, 1]
                )
                pos = [float(xy[0]), float(xy[1]), float(size[2] / 2)]
                q = Rotation.from_euler("z", yaw).as_quat().tolist()
                iid = len(truth) + 1
                bodies[iid] = int(c.createMultiBody(0, -1, vis, pos, q))
                truth[iid] = (np.array(pos), yaw)
            else:
                raise RuntimeError("could not place the targets apart")
            cam = SimCamera(cfg, c, None, bodies)
            cam.connect(timeout_s=1.0)
            frame = cam.capture(timeout_s=60.0)
            cam.close()
            for iid, (p_true, yaw_true) in truth.items():
                mask = np.asarray(frame.instance_mask) == iid
                v, u = np.nonzero(mask)
                det = _BoxDetection(
                    "wrench",
                    0.9,
                    (float(u.min()), float(v.min()), float(u.max()), float(v.max())),
                    mask,
                )
                bed = localize_tool(det, frame.depth_m, cal.intrinsics, cal.T_base_cam, on_bed)
                if bed.quality_ok:
                    bed_errs.append(np.asarray(bed.p_base_m) - p_true)
                    d_yaw = (bed.yaw_rad - yaw_true + np.pi / 2) % np.pi - np.pi / 2
                    bed_yaw_errs.append(abs(d_yaw))
                loc = localize_tool(
                    det, frame.depth_m, cal.intrinsics, cal.T_base_cam, ToolLocalizerConfig()
                )
                if not loc.quality_ok:
                    n_flagged += 1
                    continue
                errs.append(np.asarray(loc.p_base_m) - p_true)
                out_dir = p_true[:2] - T_true[:2, 3]
                out_dir = out_dir / max(float(np.linalg.norm(out_dir)), 1e-9)
                radial.append(float(errs[-1][:2] @ out_dir))
                d_yaw = (loc.yaw_rad - yaw_true + np.pi / 2) % np.pi - np.pi / 2
                yaw_errs.append(abs(d_yaw))
            for b in bodies.values():
                c.removeBody(b)
    finally:
        c.disconnect()
    e = np.abs(np.asarray(errs))
    out = {
        "n_points": float(n_points),
        "n_localized": float(len(errs)),
        "n_flagged": float(n_flagged),
        "mean_euclidean_err_m": float(np.linalg.norm(e, axis=1).mean()),
        "max_euclidean_err_m": float(np.linalg.norm(e, axis=1).max()),
        "mean_abs_err_x_m": float(e[:, 0].mean()),
        "mean_abs_err_y_m": float(e[:, 1].mean()),
        "mean_abs_err_z_m": float(e[:, 2].mean()),
        "max_component_err_m": float(e.max()),
        "mean_err_x_m": float(np.mean(np.asarray(errs)[:, 0])),
        "mean_err_y_m": float(np.mean(np.asarray(errs)[:, 1])),
        "mean_err_z_m": float(np.mean(np.asarray(errs)[:, 2])),
        "mean_radial_err_m": float(np.mean(radial)),
        "std_err_x_m": float(np.std(np.asarray(errs)[:, 0])),
        "std_err_y_m": float(np.std(np.asarray(errs)[:, 1])),
        "mean_yaw_err_deg": float(np.degrees(np.mean(yaw_errs))),
        # The same frames through the cell's profile (the bed plane known, the footprint
        # from the silhouette: ``cells.perception``): what the tool cell localises with.
        "bed_n_localized": float(len(bed_errs)),
        "bed_mean_euclidean_err_m": _mean_norm(bed_errs),
        "bed_max_euclidean_err_m": _max_norm(bed_errs),
        "bed_mean_yaw_err_deg": float(np.degrees(np.mean(bed_yaw_errs))) if bed_yaw_errs else 0.0,
        "calibration_s": t_cal,
        "total_s": time.perf_counter() - t0,
    }
    out.update({f"cal_{k}": v for k, v in calibration_errors(cal, views).items()})
    return out


# --- registration -------------------------------------------------------------------------


def _log_body(c: Any, mesh: Any, T: FloatArray) -> int:
    from common.quiet import import_pybullet

    pb = import_pybullet()

    vis = c.createVisualShape(
        pb.GEOM_MESH,
        vertices=np.asarray(mesh.vertices).tolist(),
        indices=np.asarray(mesh.faces).ravel().astype(int).tolist(),
        normals=np.asarray(mesh.vertex_normals).tolist(),
        rgbaColor=[0.5, 0.38, 0.25, 1.0],
    )
    q = Rotation.from_matrix(T[:3, :3]).as_quat().tolist()
    return int(c.createMultiBody(0, -1, vis, T[:3, 3].tolist(), q))


def random_log_pose(
    mesh: Any, rng: np.random.Generator, centre_xy: tuple[float, float]
) -> FloatArray:
    """A pose of a log lying on the floor z = 0: any turn about its axis, any heading."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler(
        "xz", [rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi)]
    ).as_matrix()
    v = np.asarray(mesh.vertices) @ T[:3, :3].T
    lo, hi = v.min(axis=0), v.max(axis=0)
    T[:3, 3] = [
        centre_xy[0] - (lo[0] + hi[0]) / 2 + rng.uniform(-0.2, 0.2),
        centre_xy[1] - (lo[1] + hi[1]) / 2 + rng.uniform(-0.2, 0.2),
        -lo[2],
    ]
    return T


def bench_registration(
    n_logs: int = 20, seed: int = 0, cfg: LogLocalizerConfig | None = None
) -> dict[str, Any]:
    """Register ``n_logs`` generated logs (seeds ``seed``..) seen from above; errors."""
    from drivers.sim.camera import SimCamera, SimCameraConfig
    from drivers.sim.logs import generate_log

    cfg = cfg or LogLocalizerConfig()
    rng = np.random.default_rng([seed, 41])
    c = _bullet()
    rows: list[dict[str, Any]] = []
    t_reg: list[float] = []
    try:
        _ground(c, (1.6, 0.0))
        cam_cfg = SimCameraConfig(
            width_px=1280, height_px=720, T_base_cam=tuple(_T_LOG_CAM.ravel()), seed=seed
        )
        for i in range(n_logs):
            lg = generate_log(seed + i)
            T_true = random_log_pose(lg.mesh, rng, (1.6, 0.0))
            body = _log_body(c, lg.mesh, T_true)
            cam = SimCamera(cam_cfg, c, None, {1: body})
            cam.connect(timeout_s=1.0)
            frame = cam.capture(timeout_s=120.0)
            cam.close()
            c.removeBody(body)
            t1 = time.perf_counter()
            model = ModelCloud.from_mesh(lg.scanned_mesh, 20000, seed=seed + i)
            loc = localize_log(
                np.asarray(frame.instance_mask) == 1,
                frame.depth_m,
                frame.intrinsics,
                _T_LOG_CAM,
                model,
                lg.log_id,
                cfg,
            )
            t_reg.append(time.perf_counter() - t1)
            T_est = np.asarray(loc.T_base_log)
            mid = np.asarray(lg.scanned_mesh.vertices).mean(axis=0)
            p_est = T_est[:3, :3] @ mid + T_est[:3, 3]
            p_true = T_true[:3, :3] @ mid + T_true[:3, 3]
            rows.append(
                {
                    "log_id": lg.log_id,
                    "rot_err_deg": float(
                        np.degrees(rotation_angle_rad(T_est[:3, :3], T_true[:3, :3]))
                    ),
                    "trans_err_m": float(np.linalg.norm(p_est - p_true)),
                    "axial_err_m": float((p_est - p_true) @ T_true[:3, 0]),
                    "axis_err_deg": float(
                        np.degrees(np.arccos(np.clip(T_est[:3, 0] @ T_true[:3, 0], -1.0, 1.0)))
                    ),
                    "fitness": loc.fitness,
                    "rmse_m": loc.rmse_m,
                    "margin": loc.margin,
                    "quality_ok": loc.quality_ok,
                    "reason": loc.reason,
                    "n_points": loc.n_points,
                }
            )
    finally:
        c.disconnect()
    rot = np.array([r["rot_err_deg"] for r in rows])
    tr = np.array([r["trans_err_m"] for r in rows])
    ok = np.array([r["quality_ok"] for r in rows])
    wrong = rot > 10.0
    return {
        "n_logs": n_logs,
        "median_rot_err_deg": float(np.median(rot)),
        "median_axis_err_deg": float(np.median([r["axis_err_deg"] for r in rows])),
        "median_trans_err_m": float(np.median(tr)),
        "p90_rot_err_deg": float(np.percentile(rot, 90)),
        "p90_trans_err_m": float(np.percentile(tr, 90)),
        "max_rot_err_deg": float(rot.max()),
        "max_trans_err_m": float(tr.max()),
        "n_flagged": int((~ok).sum()),
        "n_wrong_flip": int(wrong.sum()),  # wrong end or turn (rotation error > 10°)
        "n_wrong_flip_unflagged": int((wrong & ok).sum()),
        "median_ok_rot_err_deg": float(np.median(rot[ok])) if ok.any() else float("nan"),
        "median_ok_trans_err_m": float(np.median(tr[ok])) if ok.any() else float("nan"),
        "mean_register_s": float(np.mean(t_reg)),
        "per_log": rows,
    }


# --- printing -----------------------------------------------------------------------------


def format_registration(r: dict[str, Any]) -> str:
    """Human-readable summary of ``bench_registration``."""
    lines = [
        f"registration of {r['n_logs']} logs (log-cell camera 2.2 m, 1280x720, D435 noise)",
        f"  rotation error    median {r['median_rot_err_deg']:.3f} deg  "
        f"p90 {r['p90_rot_err_deg']:.3f}  max {r['max_rot_err_deg']:.3f} "
        f"(axis direction alone: median {r['median_axis_err_deg']:.3f})",
        f"  translation error median {r['median_trans_err_m'] * 1e3:.2f} mm  "
        f"p90 {r['p90_trans_err_m'] * 1e3:.2f}  max {r['max_trans_err_m'] * 1e3:.2f}",
        f"  flagged {r['n_flagged']}  wrong end/turn {r['n_wrong_flip']} "
        f"(unflagged {r['n_wrong_flip_unflagged']})  {r['mean_register_s']:.2f} s per log",
    ]
    for row in r["per_log"]:
        lines.append(
            f"    {row['log_id']:<28} rot {row['rot_err_deg']:6.3f} deg "
            f"(axis {row['axis_err_deg']:5.3f})  "
            f"t {row['trans_err_m'] * 1e3:6.2f} mm (axial {row['axial_err_m'] * 1e3:6.2f})  "
            f"fit {row['fitness']:.3f}  "
            f"rmse {row['rmse_m'] * 1e3:5.2f} mm  margin {row['margin']:7.3f}  "
            f"{'ok' if row['quality_ok'] else 'FLAGGED ' + row['reason']}"
        )
    return "\n".join(lines)


def format_localize(r: dict[str, float]) -> str:
    """Human-readable summary of ``bench_localize`` (paper 001: 1.03 mm mean, < 2.5 mm)."""
    mm = 1e3
    return "\n".join(
        [
            f"calibration: fx err {r['cal_fx_rel_err'] * 100:.3f} %  fy err "
            f"{r['cal_fy_rel_err'] * 100:.3f} %  cx/cy err {r['cal_cx_err_px']:.2f}/"
            f"{r['cal_cy_err_px']:.2f} px  T_base_cam "
            f"{r['cal_T_base_cam_translation_err_m'] * mm:.3f} mm"
            f" / {r['cal_T_base_cam_rotation_err_deg']:.4f} deg  RMS "
            f"{r['cal_reprojection_error_px']:.3f} px "
            f"(chain {r['cal_chain_reprojection_error_px']:.3f})",
            f"localisation of {int(r['n_localized'])}/{int(r['n_points'])} targets "
            f"(flagged {int(r['n_flagged'])})",
            f"  mean Euclidean error {r['mean_euclidean_err_m'] * mm:.3f} mm (paper 001: 1.03)  "
            f"max {r['max_euclidean_err_m'] * mm:.3f} mm",
            f"  mean |error| x {r['mean_abs_err_x_m'] * mm:.3f}  "
            f"y {r['mean_abs_err_y_m'] * mm:.3f}  "
            f"z {r['mean_abs_err_z_m'] * mm:.3f} mm; largest component "
            f"{r['max_component_err_m'] * mm:.3f} mm (paper: < 2.5)",
            f"  std x {r['std_err_x_m'] * mm:.3f}  y {r['std_err_y_m'] * mm:.3f} mm "
            f"(paper: 0.32, 0.28); mean yaw error {r['mean_yaw_err_deg']:.2f} deg; "
            f"{r['total_s']:.1f} s",
            f"the cell's profile (bed plane known): {int(r['bed_n_localized'])} localised, "
            f"mean {r['bed_mean_euclidean_err_m'] * mm:.3f} mm, "
            f"max {r['bed_max_euclidean_err_m'] * mm:.3f} mm, "
            f"yaw {r['bed_mean_yaw_err_deg']:.2f} deg",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m bench.geo [localize|registration|all] [n]``."""
    args = sys.argv[1:] if argv is None else argv
    what = args[0] if args else "all"
    if what in {"localize", "all"}:
        print(format_localize(bench_localize(int(args[1]) if len(args) > 1 else 50)))
    if what in {"registration", "all"}:
        print(format_registration(bench_registration(int(args[1]) if len(args) > 1 else 20)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
