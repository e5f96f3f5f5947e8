"""Seeded railway-maintenance tools from primitives: drill, hammer, pliers, screwdriver, wrench.

Each family (paper 001, Fig. 38) is composed of boxes and cylinders (handles, heads, jaws,
shafts) whose lengths, widths and colours vary with the seed. The masses are those of
paper 001 Table 17 and the friction coefficients are the pad-tool μ measured there; the
centre of mass follows from part densities (steel heads, plastic or wood handles), so a
hammer's lies near its head. The graspable width (across the long axis, from above) stays
inside the Fin Ray gripper's 10–120 mm range (paper 001 Table 1).

Tool frame: x along the long axis, z up, origin at the footprint centre on the resting
plane (the tool lies flat with its lowest point at z = 0).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

CLASS_IDS: dict[str, int] = {"drill": 0, "hammer": 1, "pliers": 2, "screwdriver": 3, "wrench": 4}
CLASS_NAMES: tuple[str, ...] = tuple(CLASS_IDS)

# Paper 001 Table 17: mass m (kg) and pad-tool friction coefficient μ.
TABLE17_MASS_KG: dict[str, float] = {
    "drill": 1.80,
    "hammer": 1.25,
    "pliers": 0.62,
    "screwdriver": 0.35,
    "wrench": 0.50,
}
TABLE17_FRICTION: dict[str, float] = {
    "drill": 0.46,
    "hammer": 0.50,
    "pliers": 0.48,
    "screwdriver": 0.47,
    "wrench": 0.44,
}
# Paper 001 Table 1: the gripper's size range.
GRASP_WIDTH_MIN_M = 0.010
GRASP_WIDTH_MAX_M = 0.120

_STEEL = 7850.0
_STEEL_M = (_STEEL, True)
_PLASTIC = 1200.0
_RUBBER = 1300.0
_METAL_RGB = (0.62, 0.63, 0.66)
_DARK_RGB = (0.10, 0.10, 0.11)


class PartKind(enum.Enum):
    """Primitive shape of a tool part."""

    BOX = "box"
    CYLINDER = "cylinder"  # axis along the part's local z


@dataclass(frozen=True, eq=False)
class ToolPart:
    """One primitive of a tool: box extents or (radius, radius, length) for a cylinder."""

    kind: PartKind
    size_m: tuple[float, float, float]
    T_tool_part: NDArray[np.float64]
    colour_rgb: tuple[float, float, float]
    density_kg_m3: float
    metallic: bool

    @property
    def volume_m3(self) -> float:
        """Volume of the primitive."""
        a, b, c = self.size_m
        if self.kind is PartKind.BOX:
            return a * b * c
        return float(np.pi) * a * a * c

    @property
    def area_m2(self) -> float:
        """Surface area of the primitive."""
        a, b, c = self.size_m
        if self.kind is PartKind.BOX:
            return 2.0 * (a * b + b * c + a * c)
        return 2.0 * float(np.pi) * a * (a + c)

    def mesh(self, sections: int = 20) -> trimesh.Trimesh:
        """The primitive as a triangle mesh in the tool frame."""
        if self.kind is PartKind.BOX:
            m: trimesh.Trimesh = trimesh.creation.box(extents=self.size_m)
        else:
            m = trimesh.creation.cylinder(
                radius=self.size_m[0], height=self.size_m[2], sections=sections
            )
        m.apply_transform(self.T_tool_part)
        return m


@dataclass(frozen=True, eq=False)
class GeneratedTool:
    """A generated tool: geometry (tool frame), inertial and contact properties, grasp width."""

    class_name: str
    class_id: int
    mesh: trimesh.Trimesh
    mass_kg: float
    com_m: NDArray[np.float64]  # (3,) in the tool frame
    friction: float  # pad-tool μ, paper 001 Table 17
    colour_rgb: tuple[float, float, float]  # main (housing / handle) colour
    grasp_width_m: float
    grasp_point_m: NDArray[np.float64]  # (3,) where the width is measured, tool frame
    parts: tuple[ToolPart, ...]
    specular: float  # 0..1, metallic share of the surface (shine, depth holes)
    seed: int


def T_from_xyz_rpy(
    xyz: tuple[float, float, float] | NDArray[np.float64],
    rpy: tuple[float, float, float] | NDArray[np.float64] = (0.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """4x4 transform from a translation and fixed-axis roll, pitch, yaw (rad)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", np.asarray(rpy, dtype=np.float64)).as_matrix()
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


class _Builder:
    """Collects parts in a design frame; finishes into a GeneratedTool."""

    def __init__(self) -> None:
        self.parts: list[ToolPart] = []

    def box(
        self,
        extents: tuple[float, float, float],
        xyz: tuple[float, float, float],
        rgb: tuple[float, float, float],
        mat: tuple[float, bool],
        yaw: float = 0.0,
    ) -> None:
        density, metallic = mat
        self.parts.append(
            ToolPart(
                PartKind.BOX,
                extents,
                T_from_xyz_rpy(xyz, (0.0, 0.0, yaw)),
                rgb,
                density,
                metallic,
            )
        )

    def cyl(
        self,
        radius_length: tuple[float, float],
        xyz: tuple[float, float, float],
        axis: str,
        rgb: tuple[float, float, float],
        mat: tuple[float, bool],
    ) -> None:
        radius, length = radius_length
        density, metallic = mat
        rpy = {"x": (0.0, np.pi / 2, 0.0), "y": (np.pi / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]
        self.parts.append(
            ToolPart(
                PartKind.CYLINDER,
                (radius, radius, length),
                T_from_xyz_rpy(xyz, rpy),
                rgb,
                density,
                metallic,
            )
        )

    def finish(
        self,
        class_name: str,
        seed: int,
        colour: tuple[float, float, float],
        grasp_width_m: float,
        grasp_point: tuple[float, float, float],
    ) -> GeneratedTool:
        meshes = [p.mesh() for p in self.parts]
        lo = np.min([m.bounds[0] for m in meshes], axis=0)
        hi = np.max([m.bounds[1] for m in meshes], axis=0)
        shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        S = np.eye(4)
        S[:3, 3] = shift
        parts = tuple(
            ToolPart(
                p.kind,
                p.size_m,
                _readonly(S @ p.T_tool_part),
                p.colour_rgb,
                p.density_kg_m3,
                p.metallic,
            )
            for p in self.parts
        )
        mesh: trimesh.Trimesh = trimesh.util.concatenate([p.mesh() for p in parts])  # type: ignore[assignment]
        raw = np.array([p.density_kg_m3 * p.volume_m3 for p in parts])
        centres = np.array([p.T_tool_part[:3, 3] for p in parts])
        com = (raw[:, None] * centres).sum(axis=0) / raw.sum()
        area = np.array([p.area_m2 for p in parts])
        metal = np.array([p.metallic for p in parts], dtype=np.float64)
        return GeneratedTool(
            class_name=class_name,
            class_id=CLASS_IDS[class_name],
            mesh=mesh,
            mass_kg=TABLE17_MASS_KG[class_name],
            com_m=_readonly(com),
            friction=TABLE17_FRICTION[class_name],
            colour_rgb=colour,
            grasp_width_m=float(grasp_width_m),
            grasp_point_m=_readonly(np.asarray(grasp_point) + shift),
            parts=parts,
            specular=float((area * metal).sum() / area.sum()),
            seed=seed,
        )


def _pick_colour(
    rng: np.random.Generator, palette: list[tuple[float, float, float]]
) -> tuple[float, float, float]:
    base = np.asarray(palette[int(rng.integers(len(palette)))])
    c = np.clip(base + rng.normal(0.0, 0.03, 3), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]))


def _metal(rng: np.random.Generator) -> tuple[float, float, float]:
    g = float(rng.uniform(-0.08, 0.08))
    return (_METAL_RGB[0] + g, _METAL_RGB[1] + g, _METAL_RGB[2] + g)


_HOUSING = [
    (0.95, 0.75, 0.05),
    (0.05, 0.55, 0.60),
    (0.80, 0.10, 0.10),
    (0.10, 0.30, 0.75),
    (0.95, 0.45, 0.05),
    (0.20, 0.60, 0.20),
]
_GRIPS = [
    (0.85, 0.10, 0.10),
    (0.10, 0.25, 0.80),
    (0.95, 0.70, 0.05),
    (0.95, 0.40, 0.05),
    (0.15, 0.15, 0.15),
]
_WOOD = [(0.62, 0.43, 0.22), (0.72, 0.55, 0.33), (0.15, 0.15, 0.15), (0.90, 0.55, 0.05)]


def _drill(rng: np.random.Generator, seed: int) -> GeneratedTool:
    b = _Builder()
    housing = _pick_colour(rng, _HOUSING)
    lb, rb = rng.uniform(0.17, 0.24), rng.uniform(0.026, 0.036)
    lc, rc = rng.uniform(0.04, 0.06), rb * rng.uniform(0.55, 0.75)
    lbit, rbit = rng.uniform(0.05, 0.12), rng.uniform(0.003, 0.005)
    lh, wh, th = rng.uniform(0.09, 0.13), rng.uniform(0.040, 0.055), rng.uniform(0.034, 0.044)
    bx, by, bz = rng.uniform(0.07, 0.09), rng.uniform(0.03, 0.045), rng.uniform(0.06, 0.075)
    b.cyl((rb, lb), (0.0, 0.0, rb), "x", housing, (2200.0, False))  # motor + gearbox inside
    b.cyl((rc, lc), (lb / 2 + lc / 2, 0.0, rb), "x", _DARK_RGB, (_STEEL * 0.6, False))
    b.cyl((rbit, lbit), (lb / 2 + lc + lbit / 2, 0.0, rb), "x", _metal(rng), _STEEL_M)
    hx = -lb * rng.uniform(0.10, 0.22)
    b.box((wh, lh, th), (hx, -(rb + lh / 2 - 0.01), rb), _DARK_RGB, (_PLASTIC, False))
    b.box((bx, by, bz), (hx, -(rb + lh + by / 2 - 0.01), bz / 2), housing, (2600.0, False))
    return b.finish("drill", seed, housing, wh, (hx, -(rb + lh / 2), rb))


def _hammer(rng: np.random.Generator, seed: int) -> GeneratedTool:
    b = _Builder()
    handle = _pick_colour(rng, _WOOD)
    lh, rh = rng.uniform(0.26, 0.36), rng.uniform(0.014, 0.019)
    hy, hx, hz = rng.uniform(0.09, 0.14), rng.uniform(0.026, 0.036), rng.uniform(0.026, 0.036)
    b.cyl((rh, lh), (0.0, 0.0, rh), "x", handle, (rng.uniform(650.0, 1800.0), False))
    b.box((hx, hy, hz), (lh / 2 - hx / 2, 0.0, hz / 2), _metal(rng), _STEEL_M)
    gx = -lh / 2 + lh * rng.uniform(0.25, 0.4)
    return b.finish("hammer", seed, handle, 2 * rh, (gx, 0.0, rh))


def _pliers(rng: np.random.Generator, seed: int) -> GeneratedTool:
    b = _Builder()
    grip = _pick_colour(rng, _GRIPS)
    metal = _metal(rng)
    t = rng.uniform(0.010, 0.014)
    lj, wj = rng.uniform(0.035, 0.06), rng.uniform(0.012, 0.020)
    rp = rng.uniform(0.009, 0.013)
    lh, wh = rng.uniform(0.10, 0.15), rng.uniform(0.012, 0.017)
    spread = rng.uniform(0.10, 0.20)  # rad, half-angle between the handles
    b.box((lj, wj, t), (lj / 2, 0.0, t / 2), metal, _STEEL_M)
    b.cyl((rp, t * 1.1), (0.0, 0.0, t * 0.55), "z", metal, _STEEL_M)
    for side in (-1.0, 1.0):
        yaw = side * spread
        cx, cy = -np.cos(yaw) * lh / 2, -np.sin(yaw) * lh / 2
        b.box((lh, wh, t * 1.25), (cx, cy, t * 0.625), grip, (3500.0, False), yaw=yaw)
    return b.finish("pliers", seed, grip, 2 * rp, (0.0, 0.0, t / 2))


def _screwdriver(rng: np.random.Generator, seed: int) -> GeneratedTool:
    b = _Builder()
    grip = _pick_colour(rng, _GRIPS)
    lh, rh = rng.uniform(0.08, 0.12), rng.uniform(0.012, 0.019)
    ls, rs = rng.uniform(0.08, 0.20), rng.uniform(0.0025, 0.004)
    b.cyl((rh, lh), (0.0, 0.0, rh), "x", grip, (_RUBBER, False))
    b.cyl((rh * 0.6, 0.012), (lh / 2 + 0.006, 0.0, rh), "x", grip, (_PLASTIC, False))
    b.cyl((rs, ls), (lh / 2 + 0.012 + ls / 2, 0.0, rh), "x", _metal(rng), _STEEL_M)
    b.box(
        (0.008, rs * 2.6, rs * 0.7), (lh / 2 + 0.012 + ls + 0.004, 0.0, rh), _metal(rng), _STEEL_M
    )
    return b.finish("screwdriver", seed, grip, 2 * rh, (0.0, 0.0, rh))


def _wrench(rng: np.random.Generator, seed: int) -> GeneratedTool:
    b = _Builder()
    metal = _metal(rng)
    t = rng.uniform(0.005, 0.009)
    ls, ws = rng.uniform(0.13, 0.26), rng.uniform(0.015, 0.026)
    opening = rng.uniform(0.012, 0.026)
    jaw_t = opening * rng.uniform(0.45, 0.6)
    yaw = np.deg2rad(15.0)
    b.box((ls, ws, t), (0.0, 0.0, t / 2), metal, _STEEL_M)
    back = 0.012
    hx = ls / 2 + back / 2
    b.box((back, opening + 2 * jaw_t, t), (hx, 0.0, t / 2), metal, _STEEL_M, yaw=yaw)
    c, s = np.cos(yaw), np.sin(yaw)
    for side in (-1.0, 1.0):
        oy = side * (opening / 2 + jaw_t / 2)
        ox = back / 2 + opening / 2
        b.box(
            (opening, jaw_t, t),
            (hx + c * ox - s * oy, s * ox + c * oy, t / 2),
            metal,
            _STEEL_M,
            yaw=yaw,
        )
    rr = rng.uniform(0.011, 0.018)
    b.cyl((rr, t), (-ls / 2 - rr * 0.6, 0.0, t / 2), "z", metal, _STEEL_M)
    return b.finish("wrench", seed, metal, ws, (0.0, 0.0, t / 2))


_FAMILIES = {
    "drill": _drill,
    "hammer": _hammer,
    "pliers": _pliers,
    "screwdriver": _screwdriver,
    "wrench": _wrench,
}


def generate_tool(class_name: str, seed: int) -> GeneratedTool:
    """One tool of ``class_name`` (drill, hammer, pliers, screwdriver, wrench), varied by ``seed``.

    The same (class, seed) always gives the same tool. Raises ``ValueError`` for an
    unknown class.
    """
    if class_name not in _FAMILIES:
        raise ValueError(f"unknown tool class {class_name!r}; expected one of {CLASS_NAMES}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, CLASS_IDS[class_name], 1001])
    return _FAMILIES[class_name](rng, seed)
