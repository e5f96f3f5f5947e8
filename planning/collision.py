"""Collision checks of an arm's links against the cell's boxes, in numpy.

Links are capsules between consecutive points of ``link_points_batch`` (base to
flange) plus a tool capsule along the flange normal; the cell is a set of oriented
boxes (table, bins, machine bed). The signed capsule-box distance is the minimum over
the capsule's axis of the point-box signed distance, minus the radius; that function
is convex along the axis, so a vectorised golden-section search finds it for every
(sample, link, box) triple at once. Negative distances are penetrations (the depth of
the capsule's axis inside the box plus the radius, not the minimum translation).

Chosen over pybullet closest points because it checks a whole sampled path in one
vectorised call: ``bench_collision(200, 0, pybullet=True)`` measured it about 8x faster
than resetting pybullet bodies and calling getClosestPoints per pair, agreeing within
1 mm on collision-free samples.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import PlanningError
from planning.kinematics import AUBO_I5, KR270, FloatArray

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_ITERATIONS = 30  # interval shrinks to 0.618^30 ≈ 5e-7 of the link length


class HasLinkPoints(Protocol):
    """An arm that reports points along its link chain and its flange pose."""

    name: str

    def link_points_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Points (n, p, 3) from base to flange."""
        ...

    def fk_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Flange poses (n, 4, 4)."""
        ...


@dataclass(frozen=True)
class Box:
    """An oriented box of the cell: pose of its centre and half extents."""

    name: str
    T_base_box: FloatArray  # (4, 4)
    half_extents_m: tuple[float, float, float]

    @staticmethod
    def axis_aligned(name: str, centre_m: ArrayLike, size_m: ArrayLike) -> Box:
        """A box aligned with the base frame from its centre and full size."""
        T = np.eye(4)
        T[:3, 3] = np.asarray(centre_m, dtype=np.float64)
        T.setflags(write=False)
        s = np.asarray(size_m, dtype=np.float64) / 2.0
        return Box(name, T, (float(s[0]), float(s[1]), float(s[2])))


@dataclass(frozen=True)
class LinkModel:
    """Capsule radii of the links between consecutive chain points, and the tool capsule."""

    names: tuple[str, ...]
    radii_m: tuple[float, ...]
    tool_length_m: float = 0.0  # along the flange z axis; 0 = no tool capsule
    tool_radius_m: float = 0.0

    def __post_init__(self) -> None:
        if len(self.names) != len(self.radii_m):
            raise PlanningError("one radius per link name")


# Assumed envelopes (not published as capsules): radii cover the housings.
AUBO_I5_LINKS = LinkModel(
    names=("base", "shoulder", "upper_arm", "forearm", "wrist1", "wrist2"),
    radii_m=(0.075, 0.065, 0.060, 0.050, 0.045, 0.045),
    tool_length_m=0.08,  # gripper body axis; with its 0.06 m cap it ends 0.14 m out
    tool_radius_m=0.06,
)
KR270_LINKS = LinkModel(
    names=("base", "shoulder", "upper_arm", "elbow", "forearm", "wrist"),
    radii_m=(0.45, 0.35, 0.25, 0.25, 0.20, 0.15),
)


@dataclass(frozen=True)
class CollisionConfig:
    """Required clearance and link-box pairs that may touch (a base on its table)."""

    clearance_m: float = 0.02
    ignore_pairs: frozenset[tuple[str, str]] = field(default_factory=frozenset)


@dataclass(frozen=True)
class CollisionReport:
    """Closest link-box pair over a sampled path; ok when it keeps the clearance."""

    ok: bool
    min_distance_m: float
    link: str
    box: str
    sample_index: int
    per_sample_min_m: FloatArray  # (m,) closest distance at each sample


def point_box_signed_distance(p_box: FloatArray, half: FloatArray) -> FloatArray:
    """Signed distance of points (..., 3) given in the box frame to a box of half extents."""
    q = np.abs(p_box) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    out: FloatArray = outside + inside
    return out


def capsule_box_distance(
    a_m: FloatArray, b_m: FloatArray, radius_m: FloatArray, T_box: FloatArray, half: FloatArray
) -> FloatArray:
    """Signed distance between capsules (a, b, r) and boxes, broadcasting over leading axes.

    a_m, b_m: (..., 3) in the base frame; radius_m: (...); T_box: (..., 4, 4); half: (..., 3).
    """
    R_t = np.swapaxes(T_box[..., :3, :3], -1, -2)
    t = T_box[..., :3, 3]
    a = (R_t @ (a_m - t)[..., None])[..., 0]
    b = (R_t @ (b_m - t)[..., None])[..., 0]
    shape = np.broadcast_shapes(a.shape[:-1], half.shape[:-1], np.shape(radius_m))
    # Structure of arrays: one flat row per coordinate, so every step is a 1-D pass.
    A = np.broadcast_to(a, (*shape, 3)).reshape(-1, 3).T.copy()
    D = np.broadcast_to(b, (*shape, 3)).reshape(-1, 3).T - A
    H = np.broadcast_to(half, (*shape, 3)).reshape(-1, 3).T.copy()

    def f(s: FloatArray) -> FloatArray:
        q0 = np.abs(A[0] + s * D[0]) - H[0]
        q1 = np.abs(A[1] + s * D[1]) - H[1]
        q2 = np.abs(A[2] + s * D[2]) - H[2]
        o0, o1, o2 = np.maximum(q0, 0.0), np.maximum(q1, 0.0), np.maximum(q2, 0.0)
        inside = np.minimum(np.maximum(np.maximum(q0, q1), q2), 0.0)
        out: FloatArray = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2) + inside
        return out

    n = A.shape[1]
    lo, hi = np.zeros(n), np.ones(n)
    x1, x2 = np.full(n, 1.0 - _GOLDEN), np.full(n, _GOLDEN)
    f1, f2 = f(x1), f(x2)
    for _ in range(_ITERATIONS):
        left = f1 < f2  # the minimum lies in [lo, x2]: drop (x2, hi]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        x_new = np.where(left, hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo))
        f_new = f(x_new)  # one evaluation per iteration
        x1, x2 = np.where(left, x_new, x2), np.where(left, x1, x_new)
        f1, f2 = np.where(left, f_new, f2), np.where(left, f1, f_new)
    best = np.minimum.reduce([f1, f2, f(np.zeros(n)), f(np.ones(n))]).reshape(shape)
    out: FloatArray = best - radius_m
    return out


def _link_points(robot: HasLinkPoints, links: LinkModel, q: FloatArray) -> FloatArray:
    """The arm's chain points (m, p, 3) at joints ``q``, one link radius per pair."""
    pts = robot.link_points_batch(q)
    if pts.shape[1] - 1 != len(links.radii_m):
        raise PlanningError(
            f"{robot.name}: {pts.shape[1] - 1} links but {len(links.radii_m)} radii"
        )
    return pts


def _segments(
    robot: HasLinkPoints, links: LinkModel, q: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, tuple[str, ...]]:
    pts = _link_points(robot, links, q)
    a, b = pts[:, :-1], pts[:, 1:]
    radii = np.asarray(links.radii_m)
    names = links.names
    if links.tool_length_m > 0.0:
        T = robot.fk_batch(q)
        tip = T[:, :3, 3] + links.tool_length_m * T[:, :3, 2]
        a = np.concatenate([a, T[:, None, :3, 3]], axis=1)
        b = np.concatenate([b, tip[:, None]], axis=1)
        radii = np.append(radii, links.tool_radius_m)
        names = (*names, "tool")
    return a, b, radii, names


def segment_segment_distance(
    a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray
) -> FloatArray:
    """Closest distances between the segments ``a0``-``a1`` and ``b0``-``b1`` (points
    (..., 3), broadcast): the minimum over both segments' parameters in [0, 1], found
    on the unclamped lines and clamped to each segment in turn (a point segment too)."""
    u, v, w = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("...i,...i", u, u)
    b = np.einsum("...i,...i", u, v)
    c = np.einsum("...i,...i", v, v)
    d = np.einsum("...i,...i", u, w)
    e = np.einsum("...i,...i", v, w)
    eps = 1e-12
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        # s on a's line where it comes closest to b's (parallel lines: a's start).
        s = np.where(den > eps, (b * e - c * d) / np.where(den > eps, den, 1.0), 0.0)
        s = np.clip(s, 0.0, 1.0)
        t = np.where(c > eps, (b * s + e) / np.where(c > eps, c, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        # t clamped: s again for that t.
        s = np.where(a > eps, (b * t - d) / np.where(a > eps, a, 1.0), 0.0)
        s = np.clip(s, 0.0, 1.0)
    gap = (a0 + s[..., None] * u) - (b0 + t[..., None] * v)
    out: FloatArray = np.linalg.norm(gap, axis=-1)
    return out


@dataclass(frozen=True)
class HeldReport:
    """The closest a held object's capsule comes to the arm's own links along a path."""

    ok: bool
    min_distance_m: float  # surface to surface; negative: they overlap
    link: str
    sample_index: int


def check_held(
    robot: HasLinkPoints,
    q_path_rad: ArrayLike,
    links: LinkModel,
    T_flange_tcp: FloatArray,
    ends_tcp_m: tuple[ArrayLike, ArrayLike],
    radius_m: float,
    clearance_m: float,
) -> HeldReport:
    """Whether an object held in the jaws (a capsule between ``ends_tcp_m``, in the TCP
    frame, of ``radius_m``) keeps ``clearance_m`` from every link capsule of the arm
    holding it, at every joint sample (m, 6) of a path. The gripper's own capsule
    (``LinkModel.tool_length_m``) is left out: the object is in it.

    A long tool gripped off its middle swings its far end round with the carry, and the
    folding arm met it (dev scene 34002: a drill's end pressed 119 N into the arm's link
    as the carry ended over the drill bin; the jolt broke the grip, and the drill flew
    off the bin onto the floor)."""
    q = np.atleast_2d(np.asarray(q_path_rad, dtype=np.float64))
    pts = _link_points(robot, links, q)  # (m, p, 3)
    T = robot.fk_batch(q) @ T_flange_tcp  # (m, 4, 4)
    ends = [T[:, :3, :3] @ np.asarray(e, dtype=np.float64) + T[:, :3, 3] for e in ends_tcp_m]
    d = segment_segment_distance(pts[:, :-1], pts[:, 1:], ends[0][:, None], ends[1][:, None]) - (
        np.asarray(links.radii_m)[None] + radius_m
    )  # (m, links)
    flat = int(np.argmin(d))
    si, li = np.unravel_index(flat, d.shape)
    dmin = float(d[si, li])
    return HeldReport(dmin >= clearance_m, dmin, links.names[int(li)], int(si))


def check_path(
    robot: HasLinkPoints,
    q_path_rad: ArrayLike,
    boxes: tuple[Box, ...],
    links: LinkModel,
    config: CollisionConfig | None = None,
) -> CollisionReport:
    """Closest link-box distance at every joint sample (m, 6) of a path, against clearance."""
    cfg = config or CollisionConfig()
    q = np.atleast_2d(np.asarray(q_path_rad, dtype=np.float64))
    if not boxes:
        raise PlanningError("collision check needs at least one box")
    a, b, radii, names = _segments(robot, links, q)
    T_box = np.stack([bx.T_base_box for bx in boxes])  # (k, 4, 4)
    half = np.array([bx.half_extents_m for bx in boxes])  # (k, 3)
    d = capsule_box_distance(
        a[:, :, None], b[:, :, None], radii[None, :, None], T_box[None, None], half[None, None]
    )  # (m, links, boxes)
    for i, link in enumerate(names):
        for j, bx in enumerate(boxes):
            if (link, bx.name) in cfg.ignore_pairs:
                d[:, i, j] = np.inf
    flat = int(np.argmin(d))
    s, li, bj = np.unravel_index(flat, d.shape)
    per_sample = d.reshape(len(q), -1).min(axis=1)
    per_sample.setflags(write=False)
    dmin = float(d[s, li, bj])
    return CollisionReport(
        ok=dmin >= cfg.clearance_m,
        min_distance_m=dmin,
        link=names[int(li)],
        box=boxes[int(bj)].name,
        sample_index=int(s),
        per_sample_min_m=per_sample,
    )


def _quat_z_to(direction: FloatArray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) turning +z onto a unit direction."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, direction))
    if c < -1.0 + 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    axis = np.cross(z, direction)
    w = 1.0 + c
    q = np.array([axis[0], axis[1], axis[2], w]) / math.sqrt(2.0 * w)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _pybullet_min_distances(
    a: FloatArray, b: FloatArray, radii: FloatArray, boxes: tuple[Box, ...]
) -> tuple[FloatArray, float]:
    """Per-sample closest distance with pybullet getClosestPoints, and the wall time (s)."""
    from common.quiet import import_pybullet

    pb = import_pybullet()

    cid = pb.connect(pb.DIRECT)
    try:
        lengths = np.linalg.norm(b[0] - a[0], axis=-1)
        links = [
            pb.createMultiBody(
                0,
                pb.createCollisionShape(
                    pb.GEOM_CAPSULE, radius=float(r), height=float(h), physicsClientId=cid
                ),
                physicsClientId=cid,
            )
            for r, h in zip(radii, lengths, strict=True)
        ]
        box_ids = []
        for bx in boxes:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=list(bx.half_extents_m), physicsClientId=cid
            )
            box_ids.append(
                pb.createMultiBody(
                    0, shape, basePosition=bx.T_base_box[:3, 3].tolist(), physicsClientId=cid
                )
            )
        out = np.empty(len(a))
        t0 = time.perf_counter()
        for i in range(len(a)):
            for k, body in enumerate(links):
                seg = b[i, k] - a[i, k]
                u = seg / max(float(np.linalg.norm(seg)), 1e-12)
                mid = ((a[i, k] + b[i, k]) / 2.0).tolist()
                pb.resetBasePositionAndOrientation(body, mid, _quat_z_to(u), physicsClientId=cid)
            best = math.inf
            for body in links:
                for box in box_ids:
                    pts = pb.getClosestPoints(body, box, 10.0, physicsClientId=cid)
                    if pts:
                        best = min(best, float(pts[0][8]))
            out[i] = best
        return out, time.perf_counter() - t0
    finally:
        pb.disconnect(physicsClientId=cid)


def bench_collision(samples: int = 200, seed: int = 0, pybullet: bool = False) -> dict[str, float]:
    """Wall time per path sample (µs) for the AUBO's 7 capsules against 5 axis-aligned boxes.

    With ``pybullet=True`` the same scene is also checked with pybullet's
    getClosestPoints (one body per capsule, reset every sample), and the largest
    disagreement between the two minimum distances over the collision-free samples is
    reported (inside a box pybullet reports the minimum translation, this module the
    depth of the capsule's axis plus its radius; both are negative).
    """
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(AUBO_I5.limits.lower_rad), np.asarray(AUBO_I5.limits.upper_rad)
    q = rng.uniform(lo, hi, (samples, 6))
    boxes = tuple(
        Box.axis_aligned(f"box{i}", rng.uniform(-0.6, 0.6, 3), rng.uniform(0.1, 0.4, 3))
        for i in range(5)
    )
    arm = AUBO_I5
    t0 = time.perf_counter()
    report = check_path(arm, q, boxes, AUBO_I5_LINKS)
    dt = time.perf_counter() - t0
    out = {"samples": float(samples), "numpy_us_per_sample": dt / samples * 1e6}
    if pybullet:
        a, b, radii, _ = _segments(arm, AUBO_I5_LINKS, q)
        d_pb, t_pb = _pybullet_min_distances(a, b, radii, boxes)
        out["pybullet_us_per_sample"] = t_pb / samples * 1e6
        clear = report.per_sample_min_m > 0.0  # penetration depths are defined differently
        diff = np.abs(d_pb - report.per_sample_min_m)[clear]
        out["max_abs_diff_clear_m"] = float(diff.max()) if diff.size else 0.0
        out["clear_samples"] = float(diff.size)
    return out


DEFAULT_LINKS = {AUBO_I5.name: AUBO_I5_LINKS, KR270.name: KR270_LINKS}


@dataclass(frozen=True)
class CellCollisionModel:
    """The cell's boxes with an arm's link model and clearance: one object to check paths."""

    boxes: tuple[Box, ...]
    links: LinkModel
    config: CollisionConfig = field(default_factory=CollisionConfig)

    def check(self, robot: HasLinkPoints, q_path_rad: ArrayLike) -> CollisionReport:
        """check_path of a joint path (m, 6) against this cell."""
        return check_path(robot, q_path_rad, self.boxes, self.links, self.config)


def joint_line(q0_rad: ArrayLike, q1_rad: ArrayLike, max_step_rad: float = 0.05) -> FloatArray:
    """Samples (m, 6) of the straight joint-space line from q0 to q1, both ends included."""
    q0 = np.asarray(q0_rad, dtype=np.float64)
    q1 = np.asarray(q1_rad, dtype=np.float64)
    n = max(1, math.ceil(float(np.abs(q1 - q0).max()) / max_step_rad))
    out: FloatArray = np.linspace(q0, q1, n + 1)
    return out
