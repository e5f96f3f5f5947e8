"""Do the Fin Ray's open jaws clear a tool's neighbours? The check against measured points.

The gripper comes straight down onto a grasp (``planning.tool_grasp``: TCP z down, the
fingers closing along the TCP x) and closes. In the TCP frame (z down, toward the bed):

- each finger is a box ``finger_thickness_m`` along x, ``finger_depth_m`` along y,
  reaching from ``pad_below_tcp_m`` below the TCP up ``finger_length_m``, at
  ``x = ±(open/2 + thickness/2)``; on its way down it sweeps its column from above, so a
  point in the column higher than the fingertip's final level is met (``finger_path``);
- the gripper body above the fingers (``body_size_m`` in x and y) sweeps its own column
  down to ``body_above_tcp_m`` over the TCP (``body_path``);
- between the open fingers, from the fingertips up to the body, whatever is not the
  target is caught or pushed when they close (``between_jaws``).

Every volume is grown by the margin. A neighbour counts when at least ``min_points`` of
its points fall inside (one or two stray depth samples are noise). ``jaw_clearance`` says
which volume was met first and by whom, so the cell can log what blocked a grasp.

On its way to the pregrasp the gripper swings in over the bed: ``sweep_clearance`` checks
its envelope (the fingers' span at any opening up to the widest, from the pads up, and
the body above them) at every pose of that move against the measured points, and against
a floor where the points are not known.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class JawBlock(StrEnum):
    """What the opened jaws would meet (CLEAR when nothing)."""

    CLEAR = ""
    FINGER_PATH = "finger_path"
    BODY_PATH = "body_path"
    BETWEEN_JAWS = "between_jaws"
    APPROACH = "approach"  # the gripper's envelope on its way to the pregrasp
    BELOW_FLOOR = "below_floor"  # that envelope low where no points are known


@dataclass(frozen=True)
class FinRayJaws:
    """The open Fin Ray's shape about its TCP (m); defaults: ``drivers.sim.urdf``'s."""

    finger_thickness_m: float = 0.012
    finger_depth_m: float = 0.020
    finger_length_m: float = 0.09
    pad_below_tcp_m: float = 0.03
    body_size_m: tuple[float, float] = (0.14, 0.06)  # along the closing x, across it
    body_above_tcp_m: float = 0.06


@dataclass(frozen=True)
class JawCheck:
    """The outcome of one check: what was met, by whom (names), how many points."""

    block: JawBlock
    blockers: tuple[str, ...] = ()
    points: int = 0

    @property
    def clear(self) -> bool:
        """True when nothing is in the way."""
        return self.block is JawBlock.CLEAR

    def text(self) -> str:
        """``"finger_path: hammer f2d0, unrecognised (14 points)"`` or ``"clear"``."""
        if self.clear:
            return "clear"
        return f"{self.block.value}: {', '.join(self.blockers)} ({self.points} points)"


def jaw_clearance(
    T_base_tcp: FloatArray,
    open_width_m: float,
    obstacles_base_m: FloatArray,
    obstacle_ids: NDArray[np.int32] | None,
    names: Sequence[str],
    jaws: FinRayJaws,
    margin_m: float,
    min_points: int = 3,
) -> JawCheck:
    """Whether the jaws opened to ``open_width_m`` come down onto ``T_base_tcp`` and close
    without meeting a point of ``obstacles_base_m``; ``obstacle_ids`` index ``names``
    (``-1`` or out of range: ``"unrecognised"``)."""
    pts = np.asarray(obstacles_base_m, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        return JawCheck(JawBlock.CLEAR)
    T = np.asarray(T_base_tcp, dtype=np.float64)
    local = (pts - T[:3, 3]) @ T[:3, :3]  # TCP frame: x closes, z down
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    m = margin_m
    tip_z = jaws.pad_below_tcp_m
    half_open = open_width_m / 2.0
    t = jaws.finger_thickness_m
    in_y = np.abs(y) <= jaws.finger_depth_m / 2.0 + m
    above_tips = z <= tip_z + m
    finger_x = (np.abs(x) >= half_open - m) & (np.abs(x) <= half_open + t + m)
    body_bottom_z = -jaws.body_above_tcp_m
    volumes = (
        (JawBlock.FINGER_PATH, finger_x & in_y & above_tips),
        (JawBlock.BODY_PATH,
         (np.abs(x) <= jaws.body_size_m[0] / 2.0 + m) & (np.abs(y) <= jaws.body_size_m[1] / 2.0 + m)
         & (z <= body_bottom_z + m)),
        (JawBlock.BETWEEN_JAWS,
         (np.abs(x) < half_open - m) & in_y & above_tips & (z >= body_bottom_z)),
    )  # fmt: skip
    ids = owner_indices(obstacle_ids, pts.shape[0])
    for block, inside in volumes:
        if int(inside.sum()) >= min_points:
            return _met(block, inside, ids, names)
    return JawCheck(JawBlock.CLEAR)


def owner_indices(obstacle_ids: NDArray[np.int32] | None, n: int) -> NDArray[np.int64]:
    """Each point's owner index (-1 for all without ids)."""
    if obstacle_ids is None:
        return np.full(n, -1, dtype=np.int64)
    return np.asarray(obstacle_ids, dtype=np.int64).reshape(-1)


def _met(
    block: JawBlock, inside: NDArray[np.bool_], ids: NDArray[np.int64], names: Sequence[str]
) -> JawCheck:
    """``block`` met by the points ``inside``, named by their owners (``-1`` or out of
    range: ``"unrecognised"``)."""
    who = sorted({int(i) for i in ids[inside]})
    label = [names[i] if 0 <= i < len(names) else "unrecognised" for i in who]
    return JawCheck(block, tuple(dict.fromkeys(label)), int(inside.sum()))


def sweep_clearance(
    T_base_tcp: FloatArray,
    open_width_m: float,
    obstacles_base_m: FloatArray,
    obstacle_ids: NDArray[np.int32] | None,
    names: Sequence[str],
    jaws: FinRayJaws,
    margin_m: float,
    min_points: int = 3,
    known_centre_xy_m: FloatArray | None = None,
    known_radius_m: float = math.inf,
    floor_z_m: float = -math.inf,
) -> JawCheck:
    """Whether the gripper, its jaws at any opening up to ``open_width_m``, clears
    ``obstacles_base_m`` at every pose of ``T_base_tcp`` (n, 4, 4): no ``min_points`` of
    them inside its envelope grown by ``margin_m``, the fingers' span (both fingers and
    the gap between, ``finger_depth_m`` across, from the pads up) and the body above
    them. Where the envelope reaches past ``known_radius_m`` (xy) from
    ``known_centre_xy_m``, the points there are not known: its lowest corner must stay
    above ``floor_z_m`` instead."""
    T = np.asarray(T_base_tcp, dtype=np.float64).reshape(-1, 4, 4)
    pts = np.asarray(obstacles_base_m, dtype=np.float64).reshape(-1, 3)
    m = margin_m
    tip = jaws.pad_below_tcp_m + m
    # (half x, half y, lowest z in the TCP frame, z down): the fingers, the body.
    boxes = (
        (open_width_m / 2.0 + jaws.finger_thickness_m + m, jaws.finger_depth_m / 2.0 + m, tip),
        (jaws.body_size_m[0] / 2.0 + m, jaws.body_size_m[1] / 2.0 + m,
         -jaws.body_above_tcp_m + m),
    )  # fmt: skip
    corners = np.array(
        [[sx * hx, sy * hy, lo] for hx, hy, lo in boxes for sx in (-1, 1) for sy in (-1, 1)]
    )
    low = np.einsum("nij,kj->nki", T[:, :3, :3], corners) + T[:, None, :3, 3]
    lowest_z = low[:, :, 2].min(axis=1)
    reach_xy = max(math.hypot(hx, hy) for hx, hy, _ in boxes) + tip
    if known_centre_xy_m is not None and math.isfinite(known_radius_m):
        c = np.asarray(known_centre_xy_m, dtype=np.float64)[:2]
        reach = np.hypot(T[:, 0, 3] - c[0], T[:, 1, 3] - c[1]) + reach_xy
        unknown = (reach > known_radius_m) & (lowest_z < floor_z_m)
        if unknown.any():
            return JawCheck(JawBlock.BELOW_FLOOR, (f"{float(lowest_z[unknown].min()):.3f} m",))
    if pts.shape[0] == 0:
        return JawCheck(JawBlock.CLEAR)
    ids = owner_indices(obstacle_ids, pts.shape[0])
    hit = np.zeros(pts.shape[0], dtype=bool)
    # Only the poses whose envelope comes down to the points' height can meet them, and
    # only the points within its reach of such a pose.
    for i in np.nonzero(lowest_z <= pts[:, 2].max())[0]:
        R, p = T[i, :3, :3], T[i, :3, 3]
        cand = np.nonzero(np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1]) <= reach_xy)[0]
        if cand.size == 0:
            continue
        local = (pts[cand] - p) @ R
        ax, ay, z = np.abs(local[:, 0]), np.abs(local[:, 1]), local[:, 2]
        inside = np.zeros(cand.size, dtype=bool)
        for hx, hy, lo in boxes:
            inside |= (ax <= hx) & (ay <= hy) & (z <= lo)
        hit[cand[inside]] = True
        if int(hit.sum()) >= min_points:
            return _met(JawBlock.APPROACH, hit, ids, names)
    return JawCheck(JawBlock.CLEAR)
