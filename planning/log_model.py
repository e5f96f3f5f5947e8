"""Log model: what planning knows about one natural log, built from its scanned mesh.

Paper 000 scans every log before fabrication; planning reads the scan, never the true
geometry. ``build_log_model`` slices the scanned mesh along its principal axis, fits a
circle per slice (robust to knots), and finds knots and branch stubs as surface points
far outside the local radius. The design joints (half-lap pockets) come from the
architect's model and are handed in.

Log frame: x along the log from its first end (origin at the centre of the first end
face) to the last. Angles about the axis (``angle_rad``) are measured in the section
frame of ``section_frames``: ``n1`` is the log-frame y axis projected normal to the local
tangent, ``n2 = t × n1``, and an angle φ points along ``cos φ n1 + sin φ n2``.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import structlog
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from common.errors import PlanningError

log = structlog.get_logger()


@dataclass(frozen=True)
class Species:
    """A timber species: density, bark friction, milling feed (paper 000: 400–500 mm/min)."""

    name: str
    density_kg_m3: float
    friction: float
    feed_mm_min: float
    youngs_modulus_pa: float = 10.0e9  # along the grain

    @property
    def feed_m_s(self) -> float:
        """Milling feed in SI units."""
        return self.feed_mm_min / 1000.0 / 60.0


SPECIES: dict[str, Species] = {
    "spruce": Species("spruce", 450.0, 0.55, 500.0, 10.0e9),
    "pine": Species("pine", 520.0, 0.50, 480.0, 11.0e9),
    "larch": Species("larch", 600.0, 0.48, 450.0, 12.0e9),
    "oak": Species("oak", 720.0, 0.42, 400.0, 12.5e9),
}


@dataclass(frozen=True)
class Knot:
    """A knot or branch stub: base centre on the surface, outward axis, size (log frame)."""

    position_m: NDArray[np.float64]
    direction: NDArray[np.float64]
    radius_m: float
    length_m: float
    is_branch_stub: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "position_m": self.position_m.tolist(),
            "direction": self.direction.tolist(),
            "radius_m": self.radius_m,
            "length_m": self.length_m,
            "is_branch_stub": self.is_branch_stub,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Knot:
        """Inverse of ``to_dict``."""
        return Knot(
            position_m=_ro(d["position_m"]),
            direction=_ro(d["direction"]),
            radius_m=float(d["radius_m"]),
            length_m=float(d["length_m"]),
            is_branch_stub=bool(d["is_branch_stub"]),
        )


@dataclass(frozen=True)
class HalfLapJoint:
    """A half-lap pocket with a linear profile (paper 000: depth ≤ 50 mm).

    Centred at arc length ``s_m`` along the centre line, opening toward ``angle_rad``
    about the axis; ``depth_m`` below the local mean radius, ``width_m`` along the
    axis, ``length_m`` across it (a through slot is at least the diameter long).
    """

    s_m: float
    angle_rad: float
    depth_m: float
    width_m: float
    length_m: float

    def to_dict(self) -> dict[str, float]:
        """JSON-ready form."""
        return {
            "s_m": self.s_m,
            "angle_rad": self.angle_rad,
            "depth_m": self.depth_m,
            "width_m": self.width_m,
            "length_m": self.length_m,
        }

    @staticmethod
    def from_dict(d: dict[str, Any]) -> HalfLapJoint:
        """Inverse of ``to_dict``."""
        return HalfLapJoint(**{k: float(d[k]) for k in HalfLapJoint.__dataclass_fields__})


MAX_JOINT_DEPTH_M = 0.050


def _ro(values: Any) -> NDArray[np.float64]:
    """A read-only float64 copy of ``values`` (numpy fields of frozen value objects)."""
    a = np.array(values, dtype=np.float64)
    a.setflags(write=False)
    return a


readonly_f64 = _ro


def section_frames(
    centreline_m: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Tangent ``t`` and normals ``n1``, ``n2`` (each (n,3)) along a centre-line polyline."""
    c = np.asarray(centreline_m, dtype=np.float64)
    t = np.gradient(c, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    y = np.array([0.0, 1.0, 0.0])
    n1 = y[None, :] - (t @ y)[:, None] * t
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 = np.cross(t, n1)
    return t, n1, n2


def arc_length(centreline_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cumulative arc length (m) at each centre-line point, starting at 0."""
    seg = np.linalg.norm(np.diff(centreline_m, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


@dataclass(frozen=True)
class LogModel:
    """A log as planning sees it (log frame, SI units); serialisable for the job store."""

    log_id: str
    species: Species
    length_m: float  # arc length of the centre line
    centreline_m: NDArray[np.float64]  # (n,3)
    radii_m: NDArray[np.float64]  # (n,) local mean radius per centre-line point
    knots: tuple[Knot, ...]
    design_joints: tuple[HalfLapJoint, ...]
    mass_kg: float
    com_m: NDArray[np.float64]
    surface_points_m: NDArray[np.float64] = field(repr=False)  # (m,3) decimated scan

    # --- geometry queries -------------------------------------------------------
    @property
    def s_m(self) -> NDArray[np.float64]:
        """Arc length of each centre-line point."""
        return arc_length(self.centreline_m)

    def point_at(self, s_m: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Centre-line point(s) at arc length ``s_m`` (linear between samples)."""
        s = np.atleast_1d(np.asarray(s_m, dtype=np.float64))
        grid = self.s_m
        out = np.stack([np.interp(s, grid, self.centreline_m[:, k]) for k in range(3)], axis=-1)
        return out.reshape(*np.shape(s_m), 3)

    def radius_at(self, s_m: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """Local mean radius at arc length ``s_m``."""
        return np.asarray(np.interp(s_m, self.s_m, self.radii_m), dtype=np.float64)

    def frame_at(
        self, s_m: NDArray[np.float64] | float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Section frame (t, n1, n2) at arc length ``s_m``, each (..., 3)."""
        t, n1, _ = section_frames(self.centreline_m)
        s = np.asarray(s_m, dtype=np.float64)
        grid = self.s_m

        def interp(v: NDArray[np.float64]) -> NDArray[np.float64]:
            out = np.stack([np.interp(s, grid, v[:, k]) for k in range(3)], axis=-1)
            return np.asarray(out / np.linalg.norm(out, axis=-1, keepdims=True))

        ti, n1i = interp(t), interp(n1)
        n1i = n1i - np.sum(n1i * ti, axis=-1, keepdims=True) * ti
        n1i /= np.linalg.norm(n1i, axis=-1, keepdims=True)
        return ti, n1i, np.cross(ti, n1i)

    def T_log_joint(self, joint: HalfLapJoint) -> NDArray[np.float64]:
        """Pocket frame: origin on the mean surface at the pocket centre, z out of the
        pocket (toward the cutter), x along the local tangent."""
        t, n1, n2 = self.frame_at(joint.s_m)
        z = np.cos(joint.angle_rad) * n1 + np.sin(joint.angle_rad) * n2
        T = np.eye(4)
        T[:3, 0] = t
        T[:3, 1] = np.cross(z, t)
        T[:3, 2] = z
        T[:3, 3] = self.point_at(joint.s_m) + float(self.radius_at(joint.s_m)) * z
        return T

    # --- serialisation ----------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (arrays as nested lists)."""
        return {
            "log_id": self.log_id,
            "species": {
                "name": self.species.name,
                "density_kg_m3": self.species.density_kg_m3,
                "friction": self.species.friction,
                "feed_mm_min": self.species.feed_mm_min,
                "youngs_modulus_pa": self.species.youngs_modulus_pa,
            },
            "length_m": self.length_m,
            "centreline_m": self.centreline_m.tolist(),
            "radii_m": self.radii_m.tolist(),
            "knots": [k.to_dict() for k in self.knots],
            "design_joints": [j.to_dict() for j in self.design_joints],
            "mass_kg": self.mass_kg,
            "com_m": self.com_m.tolist(),
            "surface_points_m": np.round(self.surface_points_m, 5).tolist(),
        }

    def to_json(self) -> str:
        """Serialise for the job store."""
        return json.dumps(self.to_dict(), separators=(",", ":"))

    @staticmethod
    def from_dict(d: dict[str, Any]) -> LogModel:
        """Inverse of ``to_dict``; a malformed record raises ``PlanningError``."""
        try:
            return LogModel(
                log_id=str(d["log_id"]),
                species=Species(**d["species"]),
                length_m=float(d["length_m"]),
                centreline_m=_ro(d["centreline_m"]).reshape(-1, 3),
                radii_m=_ro(d["radii_m"]),
                knots=tuple(Knot.from_dict(k) for k in d["knots"]),
                design_joints=tuple(HalfLapJoint.from_dict(j) for j in d["design_joints"]),
                mass_kg=float(d["mass_kg"]),
                com_m=_ro(d["com_m"]),
                surface_points_m=_ro(d["surface_points_m"]).reshape(-1, 3),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise PlanningError(f"malformed log model record: {exc}") from exc

    @staticmethod
    def from_json(text: str) -> LogModel:
        """Inverse of ``to_json``."""
        try:
            return LogModel.from_dict(json.loads(text))
        except json.JSONDecodeError as exc:
            raise PlanningError(f"log model is not JSON: {exc}") from exc


@dataclass(frozen=True)
class LogModelConfig:
    """How the scan is read: slice spacing, outlier rejection, knot detection."""

    slice_spacing_m: float = 0.02
    outlier_sigma: float = 2.5
    knot_threshold_m: float = 0.0035  # protrusion above the local radius
    knot_cluster_gap_m: float = 0.012
    min_knot_points: int = 3
    knot_sectors: int = 24
    knot_reference_window_m: float = 0.2
    end_margin_m: float = 0.01  # slices this close to an end face are skipped
    surface_points_max: int = 6000


def _fit_circle(pts2: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """Algebraic (Kåsa) circle fit: centre (2,), radius."""
    A = np.column_stack([2.0 * pts2, np.ones(len(pts2))])
    b = np.sum(pts2**2, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    centre = sol[:2]
    r = float(np.sqrt(max(sol[2] + centre @ centre, 1e-12)))
    return centre, r


def build_log_model(
    log_id: str,
    vertices_m: NDArray[np.float64],
    species: Species,
    design_joints: tuple[HalfLapJoint, ...],
    config: LogModelConfig | None = None,
    *,
    volume_m3: float | None = None,
    centroid_m: NDArray[np.float64] | None = None,
) -> LogModel:
    """Build a ``LogModel`` from scanned surface points in the log frame.

    ``vertices_m`` are the scanned mesh vertices; pass the scan's enclosed volume and
    centroid when the mesh is watertight, else they are estimated from the slices.
    """
    cfg = config or LogModelConfig()
    P = np.asarray(vertices_m, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 100:
        raise PlanningError(f"scan needs (n>=100, 3) points, got {P.shape}")
    mean = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - mean, full_matrices=False)
    axis = Vt[0] * (1.0 if Vt[0][0] >= 0 else -1.0)
    u = P @ axis
    u_lo, u_hi = float(u.min()), float(u.max())
    n_slices = max(int((u_hi - u_lo) / cfg.slice_spacing_m), 4)
    edges = np.linspace(u_lo + cfg.end_margin_m, u_hi - cfg.end_margin_m, n_slices + 1)
    e1 = np.cross(axis, [0.0, 0.0, 1.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    centres, radii, inlier_masks = [], [], np.zeros(len(P), dtype=bool)
    for lo, hi in itertools.pairwise(edges):
        idx = np.nonzero((u >= lo) & (u < hi))[0]
        if len(idx) < 12:
            continue
        q = P[idx] - mean
        pts2 = np.column_stack([q @ e1, q @ e2])
        keep = np.ones(len(idx), dtype=bool)
        for _ in range(4):
            c2, r = _fit_circle(pts2[keep])
            resid = np.linalg.norm(pts2 - c2, axis=1) - r
            sigma = max(float(np.std(resid[keep])), 5e-4)
            new_keep = resid < cfg.outlier_sigma * sigma
            if np.array_equal(new_keep, keep) or new_keep.sum() < 8:
                break
            keep = new_keep
        r = float(np.median(np.linalg.norm(pts2[keep] - c2, axis=1)))
        centres.append(mean + axis * (0.5 * (lo + hi) - mean @ axis) + c2[0] * e1 + c2[1] * e2)
        radii.append(r)
        inlier_masks[idx[keep]] = True
    if len(centres) < 4:
        raise PlanningError("scan too sparse to fit a centre line")
    C = np.array(centres)
    R = np.array(radii)
    # Extend the centre line to the end faces along the end tangents.
    t0 = C[1] - C[0]
    t1 = C[-1] - C[-2]
    t0 /= np.linalg.norm(t0)
    t1 /= np.linalg.norm(t1)
    first = C[0] - t0 * float(C[0] @ axis - u_lo) / float(t0 @ axis)
    last = C[-1] + t1 * float(u_hi - C[-1] @ axis) / float(t1 @ axis)
    C = np.vstack([first, C, last])
    R = np.concatenate([[R[0]], R, [R[-1]]])
    s = arc_length(C)
    knots = _find_knots(P, C, R, s, cfg)
    if volume_m3 is None:
        volume_m3 = float(np.sum(np.pi * 0.5 * (R[1:] ** 2 + R[:-1] ** 2) * np.diff(s)))
    if centroid_m is None:
        w = np.pi * R**2
        centroid_m = (C * w[:, None]).sum(axis=0) / w.sum()
    rng = np.random.default_rng(0)
    if len(P) > cfg.surface_points_max:
        P_keep = P[np.sort(rng.choice(len(P), cfg.surface_points_max, replace=False))]
    else:
        P_keep = P
    for j in design_joints:
        if not 0.0 < j.depth_m <= MAX_JOINT_DEPTH_M or not 0.0 <= j.s_m <= s[-1]:
            raise PlanningError(f"design joint out of range: {j}")
    model = LogModel(
        log_id=log_id,
        species=species,
        length_m=float(s[-1]),
        centreline_m=_ro(C),
        radii_m=_ro(R),
        knots=knots,
        design_joints=tuple(design_joints),
        mass_kg=float(volume_m3) * species.density_kg_m3,
        com_m=_ro(np.asarray(centroid_m, dtype=np.float64).copy()),
        surface_points_m=_ro(P_keep.copy()),
    )
    log.info(
        "log_model_built",
        log_id=log_id,
        length_m=round(model.length_m, 4),
        mean_radius_m=round(float(R.mean()), 4),
        knots=len(knots),
        joints=len(design_joints),
    )
    return model


def _local_reference_radius(
    P: NDArray[np.float64],
    C: NDArray[np.float64],
    s: NDArray[np.float64],
    R: NDArray[np.float64],
    *,
    s_pt: NDArray[np.float64],
    foot: NDArray[np.float64],
    dist: NDArray[np.float64],
    cfg: LogModelConfig,
) -> NDArray[np.float64]:
    """Surface radius each point is compared with: per angular sector, the median
    radius over a long stretch of the log (bark ridges and ovality are long, knots
    are short), so only short bumps stand out."""
    t, n1, _ = section_frames(C)
    n1p = np.stack([np.interp(s_pt, s, n1[:, k]) for k in range(3)], axis=-1)
    tp = np.stack([np.interp(s_pt, s, t[:, k]) for k in range(3)], axis=-1)
    radial = P - foot
    phi = np.arctan2(np.sum(radial * np.cross(tp, n1p), axis=1), np.sum(radial * n1p, axis=1))
    n_sec = cfg.knot_sectors
    n_bins = max(int(s[-1] / cfg.slice_spacing_m), 1)
    i_s = np.clip((s_pt / s[-1] * n_bins).astype(int), 0, n_bins - 1)
    i_p = ((phi + np.pi) / (2 * np.pi) * n_sec).astype(int) % n_sec
    grid = np.full((n_bins, n_sec), np.nan)
    cell = i_s * n_sec + i_p
    order = np.argsort(cell, kind="stable")
    uniq, start = np.unique(cell[order], return_index=True)
    for u_cell, chunk in zip(uniq, np.split(dist[order], start[1:]), strict=True):
        grid[u_cell // n_sec, u_cell % n_sec] = np.median(chunk)
    half = max(int(cfg.knot_reference_window_m / cfg.slice_spacing_m / 2), 1)
    ref = np.empty_like(grid)
    for b in range(n_bins):
        ref[b] = np.nanmedian(grid[max(b - half, 0) : b + half + 1], axis=0)
    fallback = np.interp((np.arange(n_bins) + 0.5) / n_bins * s[-1], s, R)
    ref = np.where(np.isnan(ref), fallback[:, None], ref)
    return np.asarray(ref[i_s, i_p], dtype=np.float64)


def _find_knots(
    P: NDArray[np.float64],
    C: NDArray[np.float64],
    R: NDArray[np.float64],
    s: NDArray[np.float64],
    cfg: LogModelConfig,
) -> tuple[Knot, ...]:
    """Cluster surface points that stand out of the local radius into knots/stubs."""
    # Project every point on the centre line polyline (nearest segment).
    seg_a, seg_b = C[:-1], C[1:]
    d = seg_b - seg_a
    L2 = np.sum(d**2, axis=1)
    tree = cKDTree(0.5 * (seg_a + seg_b))
    _, near = tree.query(P, k=min(3, len(seg_a)))
    near = np.atleast_2d(near)
    best_dist = np.full(len(P), np.inf)
    best_s = np.zeros(len(P))
    best_foot = np.zeros_like(P)
    for k in range(near.shape[1]):
        i = near[:, k]
        tt = np.clip(np.sum((P - seg_a[i]) * d[i], axis=1) / L2[i], 0.0, 1.0)
        foot = seg_a[i] + tt[:, None] * d[i]
        dist = np.linalg.norm(P - foot, axis=1)
        better = dist < best_dist
        best_dist[better] = dist[better]
        best_s[better] = s[i[better]] + tt[better] * np.sqrt(L2[i[better]])
        best_foot[better] = foot[better]
    r_local = _local_reference_radius(
        P, C, s, R, s_pt=best_s, foot=best_foot, dist=best_dist, cfg=cfg
    )
    protrusion = best_dist - r_local
    end_ok = (best_s > cfg.end_margin_m * 2) & (best_s < s[-1] - cfg.end_margin_m * 2)
    cand = np.nonzero((protrusion > cfg.knot_threshold_m) & end_ok)[0]
    if len(cand) == 0:
        return ()
    pairs = cKDTree(P[cand]).query_pairs(cfg.knot_cluster_gap_m, output_type="ndarray")
    from scipy.sparse import coo_matrix

    n = len(cand)
    adj = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_comp, labels = connected_components(adj, directed=False)
    knots: list[Knot] = []
    for c in range(n_comp):
        members = cand[labels == c]
        if len(members) < cfg.min_knot_points:
            continue
        tip = members[np.argmax(protrusion[members])]
        radial = P[members] - best_foot[members]
        direction = radial.mean(axis=0)
        direction /= np.linalg.norm(direction)
        s_mid = float(np.mean(best_s[members]))
        foot = np.array([np.interp(s_mid, s, C[:, k]) for k in range(3)])
        base = foot + direction * float(np.interp(s_mid, s, R))
        spread = P[members] - base
        lateral = spread - (spread @ direction)[:, None] * direction
        radius = max(float(np.max(np.linalg.norm(lateral, axis=1))), 0.003)
        length = float(protrusion[tip])
        knots.append(
            Knot(
                position_m=_ro(base),
                direction=_ro(direction),
                radius_m=radius,
                length_m=length,
                is_branch_stub=length > 0.015,
            )
        )
    knots.sort(key=lambda k: float(k.position_m[0]))
    return tuple(knots)


def cylinder_log_model(
    log_id: str,
    length_m: float,
    radius_m: float,
    species: Species,
    design_joints: tuple[HalfLapJoint, ...] = (),
    knots: tuple[Knot, ...] = (),
    spacing_m: float = 0.01,
) -> LogModel:
    """A straight cylindrical log along x (what-if planning, and exact test cases)."""
    x = np.arange(0.0, length_m + 1e-9, spacing_m)
    phi = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
    X, PHI = np.meshgrid(x, phi, indexing="ij")
    pts = np.stack([X, radius_m * np.cos(PHI), radius_m * np.sin(PHI)], axis=-1).reshape(-1, 3)
    extra = [
        k.position_m + h * k.direction
        for k in knots
        for h in np.linspace(0.0, k.length_m, max(int(k.length_m / 0.005), 1) + 1)
    ]
    if extra:
        pts = np.vstack([pts, np.array(extra)])
    C = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    volume = np.pi * radius_m**2 * length_m
    return LogModel(
        log_id=log_id,
        species=species,
        length_m=float(x[-1]),
        centreline_m=_ro(C),
        radii_m=_ro(np.full(len(x), radius_m)),
        knots=tuple(knots),
        design_joints=tuple(design_joints),
        mass_kg=volume * species.density_kg_m3,
        com_m=_ro([0.5 * x[-1], 0.0, 0.0]),
        surface_points_m=_ro(pts),
    )


def log_model_from_mesh(
    log_id: str,
    scanned_mesh: Any,
    species: Species,
    design_joints: tuple[HalfLapJoint, ...],
    config: LogModelConfig | None = None,
) -> LogModel:
    """``build_log_model`` from a scanned ``trimesh.Trimesh``; a watertight scan gives
    its enclosed volume and centroid for the mass and centre of mass."""
    vertices = np.asarray(scanned_mesh.vertices, dtype=np.float64)
    if bool(getattr(scanned_mesh, "is_watertight", False)) and float(scanned_mesh.volume) > 0:
        return build_log_model(
            log_id,
            vertices,
            species,
            design_joints,
            config,
            volume_m3=float(scanned_mesh.volume),
            centroid_m=np.asarray(scanned_mesh.center_mass, dtype=np.float64),
        )
    return build_log_model(log_id, vertices, species, design_joints, config)
