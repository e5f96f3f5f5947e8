"""Seeded natural logs for the simulated log-milling cell (paper 000).

A log is an analytic surface: a bowed centre line, a radius that tapers and swells
along 0.8–1.5 m (diameter around 10 cm), bark furrows as radial noise, knots (low
cones) and branch stubs (short, tilted cylinders) pushed out of the surface. The same
surface is tessellated twice: finely for the world (``mesh``) and coarser with ~1 mm
scan noise (``scanned_mesh``, what the scanner of paper 000 would return). Both meshes
are watertight tubes with flat end faces; no boolean operations are needed because
knots and stubs displace the tube's own vertices. The design joints face sideways or
down as the scene lays the log (``LogGeneratorConfig.joint_top_clearance_rad``): the
cell takes a lying log from above and cannot mill a pocket under its rail.

Log frame: x along the chord from the centre of the first end face; angles about the
axis follow ``planning.log_model.section_frames``.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray

from common.errors import PlanningError
from planning.log_model import (
    MAX_JOINT_DEPTH_M,
    SPECIES,
    HalfLapJoint,
    Knot,
    Species,
    arc_length,
    readonly_f64,
    section_frames,
)

__all__ = [
    "SPECIES",
    "GeneratedLog",
    "HalfLapJoint",
    "Knot",
    "LogGeneratorConfig",
    "Species",
    "generate_log",
]


@dataclass(frozen=True)
class LogGeneratorConfig:
    """Ranges the generator draws from, and mesh resolutions."""

    length_range_m: tuple[float, float] = (0.8, 1.5)
    diameter_range_m: tuple[float, float] = (0.085, 0.12)
    taper_range: tuple[float, float] = (0.0, 0.15)  # relative radius drop over the length
    bow_max_m: float = 0.035  # sagitta of the centre-line bow
    bark_amplitude_m: float = 0.0015
    n_knots_range: tuple[int, int] = (1, 4)
    n_stubs_range: tuple[int, int] = (0, 3)
    n_joints_range: tuple[int, int] = (2, 4)
    joint_depth_range_m: tuple[float, float] = (0.030, MAX_JOINT_DEPTH_M)
    joint_gap_m: float = 0.15  # solid wood left between neighbouring pockets
    # Least angle between a pocket's normal and the log frame's +z (up as the scene lays
    # the log on the infeed; 0 puts pockets anywhere around the log). The rail dual
    # gripper can take a lying log only from straight above, and its rail then shadows
    # the upper side from the spindle, so the joints are designed on the flanks and the
    # underside of the log as it lies (the log may still roll a little as it settles).
    joint_top_clearance_rad: float = np.pi / 2
    ring_spacing_m: float = 0.006
    n_around: int = 96
    scan_ring_spacing_m: float = 0.009
    scan_n_around: int = 72
    scan_noise_m: float = 0.001


@dataclass(frozen=True)
class GeneratedLog:
    """One generated log: true mesh, scan, ground-truth features and design joints."""

    log_id: str
    seed: int
    species: Species
    mesh: trimesh.Trimesh
    scanned_mesh: trimesh.Trimesh
    centreline_m: NDArray[np.float64]
    radii_m: NDArray[np.float64]
    knots: tuple[Knot, ...]
    design_joints: tuple[HalfLapJoint, ...]
    mass_kg: float
    com_m: NDArray[np.float64]

    @property
    def length_m(self) -> float:
        """Arc length of the centre line."""
        return float(arc_length(self.centreline_m)[-1])


@dataclass(frozen=True)
class _Feature:
    x_m: float
    phi_rad: float
    direction: NDArray[np.float64]
    radius_m: float
    length_m: float
    is_stub: bool


class _LogSurface:
    """The analytic surface p(x, φ) of one log."""

    def __init__(self, rng: np.random.Generator, cfg: LogGeneratorConfig) -> None:
        self.length_m = float(rng.uniform(*cfg.length_range_m))
        self.r0_m = 0.5 * float(rng.uniform(*cfg.diameter_range_m))
        self.taper = float(rng.uniform(*cfg.taper_range))
        bow = float(rng.uniform(0.3, 1.0)) * cfg.bow_max_m
        bow_dir = float(rng.uniform(0.0, 2 * np.pi))
        self.bow_yz = bow * np.array([np.cos(bow_dir), np.sin(bow_dir)])
        self.wave_yz = rng.normal(0.0, 0.25 * bow, size=2)
        self.swell = rng.normal(0.0, 0.04, size=3)  # low-frequency radius changes
        self.swell_phase = rng.uniform(0, 2 * np.pi, size=3)
        self.ovality = float(rng.uniform(0.0, 0.06))
        self.oval_phase = float(rng.uniform(0, np.pi))
        n_bark = 6
        self.bark_k = rng.integers(9, 23, size=n_bark)
        self.bark_amp = rng.uniform(0.4, 1.0, size=n_bark) * cfg.bark_amplitude_m / 2.0
        self.bark_phase = rng.uniform(0, 2 * np.pi, size=n_bark)
        self.bark_twist = rng.normal(0.0, 3.0, size=n_bark)  # rad per metre
        self.features: list[_Feature] = []

    def centre(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        u = x / self.length_m
        y = self.bow_yz[0] * np.sin(np.pi * u) + self.wave_yz[0] * np.sin(2 * np.pi * u)
        z = self.bow_yz[1] * np.sin(np.pi * u) + self.wave_yz[1] * np.sin(2 * np.pi * u)
        return np.stack([x, y, z], axis=-1)

    def mean_radius(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        u = x / self.length_m
        r = self.r0_m * (1.0 + self.taper * (0.5 - u))
        for k in range(3):
            r = r * (1.0 + self.swell[k] * np.sin((k + 1) * np.pi * u + self.swell_phase[k]))
        return np.asarray(r)

    def radius(self, x: NDArray[np.float64], phi: NDArray[np.float64]) -> NDArray[np.float64]:
        r = self.mean_radius(x) * (1.0 + self.ovality * np.cos(2 * (phi - self.oval_phase)))
        for k, a, p, w in zip(
            self.bark_k, self.bark_amp, self.bark_phase, self.bark_twist, strict=True
        ):
            r = r + a * np.cos(k * phi + p + w * x)
        return np.asarray(r)

    def frames(
        self, x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        return section_frames(self.centre(x))

    def grid(self, x: NDArray[np.float64], phi: NDArray[np.float64]) -> NDArray[np.float64]:
        """Surface points on an (x, φ) grid, shape (len(x), len(phi), 3)."""
        c = self.centre(x)
        _, n1, n2 = section_frames(c)
        X, PHI = np.meshgrid(x, phi, indexing="ij")
        u = np.cos(PHI)[..., None] * n1[:, None, :] + np.sin(PHI)[..., None] * n2[:, None, :]
        pts = c[:, None, :] + self.radius(X, PHI)[..., None] * u
        r_arc = self.mean_radius(X)
        for f in self.features:
            dphi = np.angle(np.exp(1j * (PHI - f.phi_rad)))
            dist = np.hypot(X - f.x_m, r_arc * dphi)
            if f.is_stub:
                h = f.length_m * np.clip((f.radius_m - dist) / (0.3 * f.radius_m), 0.0, 1.0)
            else:
                h = f.length_m * np.clip(1.0 - dist / f.radius_m, 0.0, 1.0) ** 1.5
            pts = pts + h[..., None] * f.direction
        return np.asarray(pts)


def _tube_mesh(
    surface: _LogSurface, spacing_m: float, n_around: int, phi0: float
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    n_rings = max(int(np.ceil(surface.length_m / spacing_m)) + 1, 3)
    x = np.linspace(0.0, surface.length_m, n_rings)
    phi = phi0 + np.arange(n_around, dtype=np.float64) * (2 * np.pi / n_around)
    ring = surface.grid(x, phi).reshape(-1, 3)
    c = surface.centre(np.array([0.0, surface.length_m]))
    verts = np.vstack([ring, c])
    cap0, cap1 = n_rings * n_around, n_rings * n_around + 1
    i = np.arange(n_rings - 1)[:, None]
    j = np.arange(n_around)[None, :]
    jn = (j + 1) % n_around
    a, b = i * n_around + j, i * n_around + jn
    cc, d = (i + 1) * n_around + jn, (i + 1) * n_around + j
    side = np.concatenate(
        [np.stack([a, b, cc], -1).reshape(-1, 3), np.stack([a, cc, d], -1).reshape(-1, 3)]
    )
    jj = np.arange(n_around)
    first = np.stack([np.full(n_around, cap0), (jj + 1) % n_around, jj], -1)
    last_ring = (n_rings - 1) * n_around
    last = np.stack([np.full(n_around, cap1), last_ring + jj, last_ring + (jj + 1) % n_around], -1)
    faces = np.vstack([side, first, last]).astype(np.int64)
    return verts, faces


def _away_from_top(angle_rad: float, clearance_rad: float) -> float:
    """``angle_rad`` (section-frame angle, +z at π/2) squeezed into the angles at least
    ``clearance_rad`` from +z; the identity for a clearance of 0."""
    d = float(np.angle(np.exp(1j * (angle_rad - np.pi / 2))))
    d = float(np.sign(d)) * (clearance_rad + abs(d) * (np.pi - clearance_rad) / np.pi)
    return float(np.angle(np.exp(1j * (np.pi / 2 + d))))


def _seed_for(seed: int, salt: str) -> int:
    return (seed * 1_000_003 + zlib.crc32(salt.encode())) % (2**63)


def generate_log(
    seed: int, species: str | None = None, config: LogGeneratorConfig | None = None
) -> GeneratedLog:
    """Generate log number ``seed`` (same seed, same species and config → same meshes)."""
    cfg = config or LogGeneratorConfig()
    rng = np.random.default_rng(_seed_for(seed, "log"))
    names = sorted(SPECIES)
    species_name = species if species is not None else names[int(rng.integers(len(names)))]
    if species_name not in SPECIES:
        raise PlanningError(f"unknown species {species_name!r}; known: {names}")
    sp = SPECIES[species_name]
    surf = _LogSurface(rng, cfg)
    L = surf.length_m

    # Knots and branch stubs.
    n_knots = int(rng.integers(cfg.n_knots_range[0], cfg.n_knots_range[1] + 1))
    n_stubs = int(rng.integers(cfg.n_stubs_range[0], cfg.n_stubs_range[1] + 1))
    for k in range(n_knots + n_stubs):
        is_stub = k >= n_knots
        x_k = float(rng.uniform(0.08, L - 0.08))
        phi_k = float(rng.uniform(0, 2 * np.pi))
        t, n1, n2 = surf.frames(np.array([max(x_k - 0.01, 0.0), x_k, x_k + 0.01]))
        radial = np.cos(phi_k) * n1[1] + np.sin(phi_k) * n2[1]
        if is_stub:
            tilt = float(rng.uniform(0.0, 0.6)) * (1 if rng.random() < 0.5 else -1)
            direction = radial + tilt * t[1]
            radius, length = float(rng.uniform(0.010, 0.018)), float(rng.uniform(0.02, 0.06))
        else:
            direction = radial
            radius, length = float(rng.uniform(0.010, 0.022)), float(rng.uniform(0.004, 0.009))
        direction = direction / np.linalg.norm(direction)
        surf.features.append(_Feature(x_k, phi_k, direction, radius, length, is_stub))

    # Centre line and true radius (arc-length sampled every 1 cm along x).
    x_line = np.linspace(0.0, L, max(int(L / 0.01) + 1, 10))
    centreline = surf.centre(x_line)
    s_line = arc_length(centreline)
    radii = surf.mean_radius(x_line)

    knots = []
    for f in surf.features:
        c = surf.centre(np.array([f.x_m]))
        _, n1, n2 = section_frames(surf.centre(np.array([f.x_m - 0.01, f.x_m, f.x_m + 0.01])))
        radial = np.cos(f.phi_rad) * n1[1] + np.sin(f.phi_rad) * n2[1]
        base = c[0] + float(surf.radius(np.array(f.x_m), np.array(f.phi_rad))) * radial
        knots.append(
            Knot(
                position_m=readonly_f64(base),
                direction=readonly_f64(f.direction.copy()),
                radius_m=f.radius_m,
                length_m=f.length_m,
                is_branch_stub=f.is_stub,
            )
        )

    # Design joints: separated half-lap pockets away from the ends.
    n_joints = int(rng.integers(cfg.n_joints_range[0], cfg.n_joints_range[1] + 1))
    joints: list[HalfLapJoint] = []
    s_total = float(s_line[-1])
    for _ in range(200):
        if len(joints) == n_joints:
            break
        s_j = float(rng.uniform(0.15 * s_total, 0.85 * s_total))
        width = float(rng.uniform(0.08, 0.12))
        if any(abs(s_j - j.s_m) < 0.5 * (width + j.width_m) + cfg.joint_gap_m for j in joints):
            continue
        r_loc = float(np.interp(s_j, s_line, radii))
        depth = min(float(rng.uniform(*cfg.joint_depth_range_m)), 0.9 * r_loc)
        angle = _away_from_top(float(rng.uniform(-np.pi, np.pi)), cfg.joint_top_clearance_rad)
        joints.append(HalfLapJoint(s_j, angle, depth, width, 2.0 * r_loc + 0.04))
    joints.sort(key=lambda j: j.s_m)

    verts, faces = _tube_mesh(surf, cfg.ring_spacing_m, cfg.n_around, 0.0)
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
    scan_rng = np.random.default_rng(_seed_for(seed, "scan"))
    s_verts, s_faces = _tube_mesh(
        surf,
        cfg.scan_ring_spacing_m,
        cfg.scan_n_around,
        float(scan_rng.uniform(0, 2 * np.pi / cfg.scan_n_around)),
    )
    s_verts = s_verts + scan_rng.normal(0.0, cfg.scan_noise_m, size=s_verts.shape) / np.sqrt(3)
    scanned = trimesh.Trimesh(vertices=s_verts, faces=s_faces, process=False)
    volume = float(mesh.volume)
    return GeneratedLog(
        log_id=f"log-{seed:06d}-{species_name}",
        seed=seed,
        species=sp,
        mesh=mesh,
        scanned_mesh=scanned,
        centreline_m=readonly_f64(centreline),
        radii_m=readonly_f64(np.asarray(radii, dtype=np.float64)),
        knots=tuple(knots),
        design_joints=tuple(joints),
        mass_kg=volume * sp.density_kg_m3,
        com_m=readonly_f64(np.asarray(mesh.center_mass, dtype=np.float64).copy()),
    )
