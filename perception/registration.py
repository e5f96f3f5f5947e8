"""Registration of a scanned log mesh to a partial scene cloud ("digital twin matching").

Paper 000 matches each log's 3-D scan to what the depth camera sees to get the log's
6-DOF pose. The camera sees only the top of a log, so:

- correspondences run **scene → model**: every scene point looks for its nearest model
  point (a KD-tree over the model, ``scipy.spatial.cKDTree``, built once in the model
  frame), never the other way, so the unseen underside of the model costs nothing;
- the coarse alignment puts the principal axes (PCA) of both clouds on top of each
  other. The first axis (along the log) is well defined; the other two are not (a log's
  section is nearly round, the scene's are set by the view), so the hypotheses are the
  two ends (the first axis's sign) times ``n_roll`` turns about the axis. The four proper
  sign flips of the PCA frame are the turns 0 and π of both ends, so they are among
  them. Each hypothesis is translated so that the centroid of the model points that
  face the camera (back-face culling by the normals) meets the scene centroid;
- every hypothesis runs a short ICP on a subsample; the best few run to convergence on
  all points. ICP is point-to-plane (Gauss-Newton on ``n·(R x + t − m)``) or
  point-to-point (Kabsch), with correspondences gated by a shrinking maximum distance
  and Huber weights;
- the winner is scored by a truncated quadratic (MSAC) over all points. A log is nearly
  symmetric about its axis and end to end: bow, taper, knots and stubs must decide. When
  the runner-up with a different pose (more than ``distinct_rot_deg`` apart) scores
  within ``min_margin`` of the winner, the result is flagged ambiguous;
- a near-cylinder also leaves the slide along its axis almost free (ICP stops within a
  centimetre or so of the truth), so the model is then slid until its camera-facing part
  spans the same axial interval as the scene (the ends decide), and ICP finishes with
  that slide locked. A scene much shorter than the model's visible part (occlusion, the
  wrong log) or longer than the model is flagged.

A poor or ambiguous fit is ``quality_ok=False`` with a reason; a pose is never returned
silently. Broken inputs (wrong shapes, non-finite points) raise ``PerceptionError``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

import numpy as np
import structlog
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from common.errors import PerceptionError
from perception.geometry import invert_T, readonly, transform_points, voxel_downsample

log = structlog.get_logger()

FloatArray = NDArray[np.float64]


class RegistrationReason(StrEnum):
    """Why a log registration is not good enough to use (OK when it is)."""

    OK = ""
    TOO_FEW_POINTS = "too_few_scene_points"  # fewer than min_points after downsampling
    LOW_FITNESS = "low_fitness"  # too few scene points near the model surface
    HIGH_RMSE = "high_rmse"  # the inliers sit too far from the surface
    AMBIGUOUS = "ambiguous_symmetry"  # a distinct pose scores within min_margin
    TOO_LONG = "scene_longer_than_model"  # scene extends past the model's ends
    PARTIAL = "scene_shorter_than_model"  # covers too little of the visible model


@dataclass(frozen=True)
class RegistrationConfig:
    """Settings of the coarse search, ICP and the quality gate (SI units)."""

    method: Literal["point_to_plane", "point_to_point"] = "point_to_plane"
    voxel_m: float = 0.006  # scene downsampling (averages depth noise too)
    n_roll: int = 12  # turns about the principal axis per end
    coarse_points: int = 600
    coarse_iterations: int = 15
    n_refine: int = 3  # best coarse hypotheses refined on all points
    max_iterations: int = 60
    max_distance_schedule_m: tuple[float, ...] = (0.06, 0.03, 0.02)
    huber_m: float = 0.008
    converge_translation_m: float = 1e-5
    converge_rotation_rad: float = 1e-5
    inlier_distance_m: float = 0.02  # fitness / RMSE / MSAC threshold
    min_points: int = 150
    min_fitness: float = 0.9
    max_rmse_m: float = 0.012
    min_margin: float = 0.02  # relative MSAC gap to the best distinct runner-up
    distinct_rot_deg: float = 10.0
    max_length_ratio: float = 1.15  # scene extent along the axis vs the model's
    min_coverage: float = 0.9  # scene span / camera-facing model span (occlusion, wrong log)
    max_coverage: float = 1.05
    align_ends: bool = True  # axial position from the ends (see _align_ends)
    end_facing_cos: float = 0.3  # model points the camera sees well
    end_percentile: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_roll < 1 or self.n_refine < 1 or not self.max_distance_schedule_m:
            raise PerceptionError(f"invalid RegistrationConfig {self}")


@dataclass(frozen=True, eq=False)
class ModelCloud:
    """A model surface as points and unit normals (model frame), with its PCA frame."""

    points_m: FloatArray
    normals: FloatArray
    centroid_m: FloatArray
    axes: FloatArray  # (3, 3) columns: principal axes, longest first, right-handed
    extent_m: FloatArray  # (3,) extent along each axis
    tree: cKDTree = field(repr=False)

    @classmethod
    def from_points(cls, points_m: FloatArray, normals: FloatArray) -> ModelCloud:
        """Model from points (N, 3) and normals (N, 3)."""
        p = np.asarray(points_m, dtype=np.float64)
        n = np.asarray(normals, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape or p.shape[0] < 10:
            raise PerceptionError(f"model needs (N>=10, 3) points and normals, got {p.shape}")
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        c, E = pca_frame(p)
        proj = (p - c) @ E
        ext = proj.max(axis=0) - proj.min(axis=0)
        return cls(readonly(p), readonly(n), readonly(c), readonly(E), readonly(ext), cKDTree(p))

    @classmethod
    def from_mesh(cls, mesh: trimesh.Trimesh, n_points: int = 20000, seed: int = 0) -> ModelCloud:
        """Model sampled evenly (by area) over a mesh's faces, with face normals."""
        pts, face_idx = trimesh.sample.sample_surface_even(mesh, n_points, seed=seed)
        if len(pts) < 0.8 * n_points:  # rejection sampling may fall short; top up
            more, more_idx = trimesh.sample.sample_surface(mesh, n_points - len(pts), seed=seed)
            pts = np.vstack([pts, more])
            face_idx = np.concatenate([face_idx, more_idx])
        normals = np.asarray(mesh.face_normals)[face_idx]
        return cls.from_points(np.asarray(pts, dtype=np.float64), normals)


@dataclass(frozen=True)
class RegistrationResult:
    """``T_scene_model`` (base ← model when the scene is in the base frame) and its quality."""

    T_scene_model: FloatArray
    fitness: float  # share of scene points within inlier_distance_m of the model surface
    rmse_m: float  # RMS point-to-plane distance of those inliers
    msac: float  # mean truncated squared distance (m²), the score that picked the pose
    margin: float  # relative MSAC gap to the best distinct runner-up (inf if none)
    coverage: float  # scene span along the axis / span of the camera-facing model
    n_scene_points: int
    n_iterations: int
    converged: bool
    hypothesis: tuple[int, float]  # (end sign, roll rad) of the winning start
    quality_ok: bool
    reason: RegistrationReason = RegistrationReason.OK


def pca_frame(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Centroid and principal axes (columns, by decreasing variance, det +1)."""
    p = np.asarray(points, dtype=np.float64)
    c = p.mean(axis=0)
    w, V = np.linalg.eigh(np.cov((p - c).T))
    E = V[:, np.argsort(w)[::-1]]
    if np.linalg.det(E) < 0:
        E[:, 2] = -E[:, 2]
    return c, E


def rot_about_x(theta: float) -> FloatArray:
    """Rotation by ``theta`` about x."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _exp_so3(w: FloatArray) -> FloatArray:
    th = float(np.linalg.norm(w))
    K: FloatArray = np.array(
        [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]], dtype=np.float64
    )
    out: FloatArray = np.eye(3) + K
    if th >= 1e-12:
        out = np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * (K @ K)
    return out


def rotation_angle_rad(R_a: FloatArray, R_b: FloatArray) -> float:
    """Angle of ``R_aᵀ R_b``."""
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def _kabsch(x: FloatArray, y: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Weighted R, t minimising Σ w |R x + t − y|²."""
    ws = w / max(float(w.sum()), 1e-12)
    cx, cy = ws @ x, ws @ y
    H = (x - cx).T @ ((y - cy) * ws[:, None])
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0)])
    R: FloatArray = Vt.T @ D @ U.T
    t: FloatArray = cy - R @ cx
    return R, t


@dataclass
class _IcpState:
    T_ms: FloatArray  # model ← scene
    n_iter: int = 0
    converged: bool = False


def _icp(
    model: ModelCloud,
    scene: FloatArray,
    T_ms: FloatArray,
    cfg: RegistrationConfig,
    max_iterations: int,
    lock_axis: FloatArray | None = None,
    schedule_m: tuple[float, ...] | None = None,
) -> _IcpState:
    """ICP moving scene points into the model frame; returns the refined ``T_model_scene``.

    ``lock_axis`` (a model-frame unit vector) forbids translation along it.
    """
    st = _IcpState(T_ms.copy())
    sched = schedule_m or cfg.max_distance_schedule_m
    B = np.eye(3)
    if lock_axis is not None:
        u = np.asarray(lock_axis, dtype=np.float64) / np.linalg.norm(lock_axis)
        B = np.linalg.svd(np.eye(3) - np.outer(u, u))[0][:, :2]  # basis across the axis
    per_stage = max(max_iterations // len(sched), 1)
    for stage, d_max in enumerate(sched):
        for _ in range(per_stage):
            x = transform_points(st.T_ms, scene)
            dist, idx = model.tree.query(x, distance_upper_bound=d_max)
            ok = np.isfinite(dist)
            if int(ok.sum()) < 6:
                return st
            xs, m, n = x[ok], model.points_m[idx[ok]], model.normals[idx[ok]]
            if cfg.method == "point_to_plane":
                r = np.einsum("ij,ij->i", xs - m, n)
                w = np.minimum(1.0, cfg.huber_m / np.maximum(np.abs(r), 1e-12))
                J = np.hstack([np.cross(xs, n), n @ B])
                A = (J * w[:, None]).T @ J + 1e-9 * np.eye(J.shape[1])
                b = -(J * w[:, None]).T @ r
                delta = np.linalg.solve(A, b)
                dR, dt = _exp_so3(delta[:3]), B @ delta[3:]
            else:
                r = np.linalg.norm(xs - m, axis=1)
                w = np.minimum(1.0, cfg.huber_m / np.maximum(r, 1e-12))
                dR, dt = _kabsch(xs, m, w)
                dt = B @ (B.T @ dt)
            dT = np.eye(4)
            dT[:3, :3], dT[:3, 3] = dR, dt
            st.T_ms = dT @ st.T_ms
            st.n_iter += 1
            small_t = float(np.linalg.norm(dt)) < cfg.converge_translation_m
            small_r = rotation_angle_rad(np.eye(3), dR) < cfg.converge_rotation_rad
            if small_t and small_r:
                if stage == len(sched) - 1:
                    st.converged = True
                    return st
                break
    return st


def _residuals(model: ModelCloud, scene: FloatArray, T_ms: FloatArray, d: float) -> FloatArray:
    """Point-to-plane distance per scene point (inf where no model point within ``d``)."""
    x = transform_points(T_ms, scene)
    dist, idx = model.tree.query(x, distance_upper_bound=d)
    out = np.full(x.shape[0], np.inf)
    ok = np.isfinite(dist)
    out[ok] = np.abs(np.einsum("ij,ij->i", x[ok] - model.points_m[idx[ok]], model.normals[idx[ok]]))
    return out


def _msac(res: FloatArray, tau: float) -> float:
    return float(np.mean(np.minimum(np.square(res), tau * tau)))


def _start_pose(
    model: ModelCloud,
    R_sm: FloatArray,
    c_scene: FloatArray,
    view_origin: FloatArray | None,
) -> FloatArray:
    """``T_scene_model`` with rotation ``R_sm`` and the camera-facing model centroid on the
    scene centroid."""
    t = c_scene - R_sm @ model.centroid_m
    if view_origin is not None:
        for _ in range(2):
            p = model.points_m @ R_sm.T + t
            facing = np.einsum("ij,ij->i", model.normals @ R_sm.T, view_origin - p) > 0
            if int(facing.sum()) < 10:
                break
            t = c_scene - R_sm @ model.points_m[facing].mean(axis=0)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_sm, t
    return T


def register(
    model: ModelCloud,
    scene_points_m: FloatArray,
    cfg: RegistrationConfig | None = None,
    view_origin_m: FloatArray | None = None,
) -> RegistrationResult:
    """Pose of ``model`` in the frame of ``scene_points_m`` (N, 3), a partial view.

    ``view_origin_m`` (the camera centre in the scene frame) enables back-face culling
    for the coarse translation; without it the model centroid meets the scene centroid.
    """
    cfg = cfg or RegistrationConfig()
    s = np.asarray(scene_points_m, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 3 or not np.all(np.isfinite(s)):
        raise PerceptionError(f"scene points must be finite (N, 3), got {s.shape}")
    o = None if view_origin_m is None else np.asarray(view_origin_m, dtype=np.float64).reshape(3)
    s = voxel_downsample(s, cfg.voxel_m)
    n = s.shape[0]
    if n < cfg.min_points:
        return _fail(n, RegistrationReason.TOO_FEW_POINTS)
    c_s, E_s = pca_frame(s)
    ext_s = np.ptp((s - c_s) @ E_s[:, 0])
    rng = np.random.default_rng(cfg.seed)
    sub = s[rng.choice(n, size=min(n, cfg.coarse_points), replace=False)]
    tau = cfg.inlier_distance_m

    # Coarse: both ends × n_roll turns about the principal axis.
    coarse: list[tuple[float, FloatArray, int, float]] = []
    for end in (1, -1):
        flip = np.diag([float(end), float(end), 1.0])  # proper: x and y flip together
        for k in range(cfg.n_roll):
            roll = 2.0 * np.pi * k / cfg.n_roll
            R_sm = E_s @ rot_about_x(roll) @ flip @ model.axes.T
            T_sm = _start_pose(model, R_sm, c_s, o)
            st = _icp(model, sub, invert_T(T_sm), cfg, cfg.coarse_iterations)
            score = _msac(_residuals(model, sub, st.T_ms, tau), tau)
            coarse.append((score, st.T_ms, end, roll))
    coarse.sort(key=lambda c: c[0])

    # Refine the best distinct starts on all points.
    refined: list[tuple[float, FloatArray, _IcpState, int, float]] = []
    for score0, T_ms0, end, roll in coarse:
        del score0
        if len(refined) >= cfg.n_refine:
            break
        if any(_same_pose(T_ms0, r[1], cfg) for r in refined):
            continue
        st = _icp(model, s, T_ms0, cfg, cfg.max_iterations)
        refined.append((_msac(_residuals(model, s, st.T_ms, tau), tau), st.T_ms, st, end, roll))
    refined.sort(key=lambda r: r[0])
    best_score, T_ms, st, end, roll = refined[0]
    others = [r[0] for r in refined[1:] if not _same_pose(T_ms, r[1], cfg)]
    margin = (min(others) - best_score) / max(best_score, 1e-12) if others else float("inf")

    coverage = 1.0
    if cfg.align_ends:
        T_ms, span_s, span_m = _align_ends(model, s, T_ms, o, cfg)
        coverage = span_s / max(span_m, 1e-9)
        st = _icp(
            model,
            s,
            T_ms,
            cfg,
            cfg.max_iterations // 2,
            lock_axis=model.axes[:, 0],
            schedule_m=cfg.max_distance_schedule_m[-1:],
        )
        T_ms = st.T_ms

    res = _residuals(model, s, T_ms, tau)
    inl = res <= tau
    fitness = float(inl.mean())
    rmse = float(np.sqrt(np.mean(np.square(res[inl])))) if inl.any() else float("inf")
    reason = RegistrationReason.OK
    if (
        ext_s > cfg.max_length_ratio * float(model.extent_m[0]) + 2 * cfg.voxel_m
        or coverage > cfg.max_coverage
    ):
        reason = RegistrationReason.TOO_LONG
    elif coverage < cfg.min_coverage:
        reason = RegistrationReason.PARTIAL
    elif fitness < cfg.min_fitness:
        reason = RegistrationReason.LOW_FITNESS
    elif rmse > cfg.max_rmse_m:
        reason = RegistrationReason.HIGH_RMSE
    elif margin < cfg.min_margin:
        reason = RegistrationReason.AMBIGUOUS
    T_sm = invert_T(T_ms)
    log.debug(
        "log_registered",
        n_points=n,
        fitness=fitness,
        rmse_m=rmse,
        margin=margin,
        coverage=coverage,
        iterations=st.n_iter,
        reason=reason,
    )
    return RegistrationResult(
        T_scene_model=readonly(T_sm),
        fitness=fitness,
        rmse_m=rmse,
        msac=best_score,
        margin=float(margin),
        coverage=coverage,
        n_scene_points=n,
        n_iterations=st.n_iter,
        converged=st.converged,
        hypothesis=(end, float(roll)),
        quality_ok=reason == RegistrationReason.OK,
        reason=reason,
    )


def _align_ends(
    model: ModelCloud,
    scene: FloatArray,
    T_ms: FloatArray,
    view_origin: FloatArray | None,
    cfg: RegistrationConfig,
) -> tuple[FloatArray, float, float]:
    """Slide the model along its axis so that its camera-facing part and the scene span
    the same interval (robust percentiles): the ends fix the axial position, which a
    near-cylinder leaves almost free for ICP. Returns the pose and both spans (m)."""
    T_sm = invert_T(T_ms)
    R, t = T_sm[:3, :3], T_sm[:3, 3]
    a = R @ model.axes[:, 0]
    p = model.points_m @ R.T + t
    if view_origin is not None:
        ray = view_origin - p
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        facing = np.einsum("ij,ij->i", model.normals @ R.T, ray) > cfg.end_facing_cos
        if int(facing.sum()) >= 10:
            p = p[facing]
    q = cfg.end_percentile
    s_lo, s_hi = np.percentile(scene @ a, [q, 100.0 - q])
    m_lo, m_hi = np.percentile(p @ a, [q, 100.0 - q])
    shift = 0.5 * ((s_lo + s_hi) - (m_lo + m_hi))
    T_sm = T_sm.copy()
    T_sm[:3, 3] = t + shift * a
    return invert_T(T_sm), float(s_hi - s_lo), float(m_hi - m_lo)


def _same_pose(T_a: FloatArray, T_b: FloatArray, cfg: RegistrationConfig) -> bool:
    return bool(rotation_angle_rad(T_a[:3, :3], T_b[:3, :3]) < np.deg2rad(cfg.distinct_rot_deg))


def _fail(n: int, reason: RegistrationReason) -> RegistrationResult:
    return RegistrationResult(
        T_scene_model=readonly(np.eye(4)),
        fitness=0.0,
        rmse_m=float("inf"),
        msac=float("inf"),
        margin=0.0,
        coverage=0.0,
        n_scene_points=n,
        n_iterations=0,
        converged=False,
        hypothesis=(1, 0.0),
        quality_ok=False,
        reason=reason,
    )
