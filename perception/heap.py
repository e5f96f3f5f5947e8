"""A heap on the bed from one frame: what lies on what, what else stands up, what nobody
recognised.

Everything here comes from the instance masks and the *measured* depth, seen through
``T_base_cam``:

- ``HeapView.of``: the height of every pixel over the bed, the bed's relief (pixels that
  stand between ``min_height_m`` and ``max_height_m`` over it) and which mask owns each;
- ``lies_on``: object ``j`` lies on object ``i`` where their masks meet and ``j``'s
  surface along the seam stands higher than ``i``'s by ``on_top_min_m`` (the visible
  part of a tool ends where another covers it, and the cover is the higher one);
- ``obstacles_for``: the relief's points outside one object's own mask, thinned to one
  per voxel, each with the index of the mask it belongs to (-1: no mask; a stone, a
  twig, a tool nobody detected): what the jaws opened around that object must clear;
- ``unrecognised_regions``: parts of the relief no mask explains and that are the size
  of a tool (longer and wider than the stones, bolts and twigs of a ballast bed);
- ``relief_points``: all of the relief, thinned: where something stands on the bed now.

With the bed's tray (``HeapConfig.tray``, ``TrayWalls``) the walls stay in the relief
(the jaws and the arm must clear them like any other point) but are never an
unrecognised object; what lies on a wall or past it still is. ``bed_out_of_view`` says
which parts of the tray a camera cannot see.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from drivers.base import CameraIntrinsics, RGBDFrame
from perception.geometry import invert_T, pixels_to_base, project_base_points, transform_points

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class TrayWalls:
    """The bed's tray as perception knows it: the inside of its walls (x_min, x_max,
    y_min, y_max in the base frame, m), their height over the bed and their thickness."""

    inner_xy_m: tuple[float, float, float, float]
    wall_height_m: float
    wall_thickness_m: float

    def wall_mask(self, points_base_m: FloatArray, bed_z_m: float, margin_m: float) -> BoolArray:
        """Which of ``points_base_m`` (..., 3; NaN where no depth) lie on the walls, as a
        mask of shape (...): the walls' boxes grown by ``margin_m`` (a face reads a few mm
        either side of it, the top as high)."""
        # A tool lying on a wall stands higher and is not the wall's; nor is what lies
        # past its outer face.
        x0, x1, y0, y1 = self.inner_xy_m
        t, m = self.wall_thickness_m, margin_m
        x, y, z = points_base_m[..., 0], points_base_m[..., 1], points_base_m[..., 2]
        with np.errstate(invalid="ignore"):
            inside = (x > x0 + m) & (x < x1 - m) & (y > y0 + m) & (y < y1 - m)
            within = (x > x0 - t - m) & (x < x1 + t + m) & (y > y0 - t - m) & (y < y1 + t + m)
            low = z - bed_z_m < self.wall_height_m + m
        return np.asarray(within & ~inside & low, dtype=bool)


@dataclass(frozen=True)
class HeapConfig:
    """How a heap is read from a frame (lengths in metres, pixels where said)."""

    bed_z_m: float = 0.0
    min_height_m: float = 0.004  # relief: this far over the bed ...
    max_height_m: float = 0.15  # ... and no higher (the arm, something held over the bed)
    seam_px: int = 3  # how far from a neighbour's mask the seam's pixels lie
    min_seam_px: int = 12  # fewer seam pixels on either side: the masks do not meet
    on_top_min_m: float = 0.006  # a seam step this high: the higher object lies on the other
    own_margin_px: int = 2  # an object's own mask grown by this before its obstacles
    # Obstacle points stand this high over the bed by their own depth: lower is the
    # ballast's roughness, the depth noise and a silhouette's fringe (the fingertips stop
    # 4 mm over the bed, and a Fin Ray pushes aside what lies flatter than this).
    obstacle_min_height_m: float = 0.007
    fringe_px: int = 3  # unowned relief this close to a mask belongs to that object
    median_px: int = 5  # the height is median-filtered over this window (3 or 5)
    voxel_m: float = 0.004  # obstacle points kept one per voxel
    # Obstacles kept within this (xy) of the object: its jaws' neighbours, and the bed the
    # gripper swings in low over on its way to the pregrasp (``cells.tool_planner``).
    neighbourhood_m: float = 0.6
    # An unrecognised region is reported when it is tool-sized: longer than the ballast's
    # stones (<= 7 cm) and bolts (<= 9 cm), wider than its twigs (<= 16 mm across).
    region_min_length_m: float = 0.11
    region_min_width_m: float = 0.022
    # ... or narrower but standing this high: a tool on its edge, not a twig lying flat
    # (B72 scene 25500: a pliers on its edge, 10 mm across from above and 46 mm high, no
    # region, and the run ended in ``Done`` with it on the bed).
    region_edge_min_top_m: float = 0.03
    # A region reported by the last look stays reported while this share of
    # ``region_min_length_m`` of it is measured within ``region_keep_radius_m`` of where
    # it was: relief does not shrink by itself, the measure of it does (B99 35309: a
    # screwdriver propped on the far wall, its handle read 0.12 m in one look and under
    # 0.11 m in the next, and the run ended in ``Done`` with it on the bed).
    region_keep_share: float = 0.7
    region_keep_radius_m: float = 0.05
    region_min_px: int = 150
    region_mask_margin_px: int = 4  # masks grown by this before what is left over counts
    # The bed's tray; None: no walls. Its walls' points, grown by ``tray_margin_m``, are
    # relief (obstacles) but never an unrecognised object.
    tray: TrayWalls | None = None
    tray_margin_m: float = 0.012


@dataclass(frozen=True)
class Region:
    """A part of the bed's relief that no mask explains (base frame, m; pixel box)."""

    centre_base_m: tuple[float, float, float]
    length_m: float
    width_m: float
    height_m: float
    box_px: tuple[int, int, int, int]  # u0, v0, u1, v1
    # Its pixels (h, w), read-only: what localises it as an unrecognised target.
    mask: BoolArray | None = field(default=None, compare=False, repr=False)

    def text(self) -> str:
        """``"0.19 x 0.03 m, 24 mm high, at (0.512, -0.104) m, pixels (301, 188)-(355, 240)"``."""
        x, y, _ = self.centre_base_m
        u0, v0, u1, v1 = self.box_px
        return (f"{self.length_m:.2f} x {self.width_m:.2f} m, {self.height_m * 1e3:.0f} mm high,"
                f" at ({x:.3f}, {y:.3f}) m, pixels ({u0}, {v0})-({u1}, {v1})")  # fmt: skip


def _grow(mask: BoolArray, px: int) -> BoolArray:
    import cv2

    if px <= 0:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return np.asarray(cv2.dilate(mask.astype(np.uint8), k), dtype=bool)


@dataclass(frozen=True, eq=False)
class HeapView:
    """One frame's heap: base-frame points and heights per pixel, the relief, the owners."""

    config: HeapConfig
    points_base_m: FloatArray  # (h, w, 3), NaN where the depth is missing
    height_m: FloatArray  # (h, w) over the bed, NaN where the depth is missing
    relief: BoolArray  # (h, w)
    owner: NDArray[np.int32]  # (h, w) index of the mask holding the pixel, -1 none
    masks: tuple[BoolArray, ...]
    on_wall: BoolArray  # (h, w) the pixel's point lies on a wall of the bed's tray

    @classmethod
    def of(
        cls,
        frame: RGBDFrame,
        T_base_cam: FloatArray,
        masks: Sequence[BoolArray],
        config: HeapConfig | None = None,
    ) -> HeapView:
        """The heap in ``frame`` with the objects' ``masks`` (same size as the frame)."""
        cfg = config or HeapConfig()
        d = np.asarray(frame.depth_m, dtype=np.float64)
        h, w = d.shape[:2]
        pts = np.full((h, w, 3), np.nan)
        ok = np.isfinite(d) & (d > 0.0)
        vv, uu = np.nonzero(ok)
        if vv.size:
            uv = np.column_stack([uu, vv]).astype(np.float64)
            pts[vv, uu] = pixels_to_base(uv, d[vv, uu], frame.intrinsics, T_base_cam)
        height = pts[..., 2] - cfg.bed_z_m
        relief = _relief(height, cfg)
        owner = np.full((h, w), -1, dtype=np.int32)
        kept = []
        for i, given in enumerate(masks):
            m = np.asarray(given, dtype=bool)
            if m.shape != (h, w):
                raise ValueError(f"mask {i} is {m.shape}, the frame {(h, w)}")
            owner[m & (owner < 0)] = i
            kept.append(m)
        # The relief runs a pixel or two past a mask's edge (the depth's mixed pixels at a
        # silhouette): that fringe is the object's, not an unknown neighbour's.
        for r in range(1, cfg.fringe_px + 1):
            for i, m in enumerate(kept):
                owner[_grow(m, r) & relief & (owner < 0)] = i
        on_wall = (
            np.zeros((h, w), dtype=bool)
            if cfg.tray is None
            else cfg.tray.wall_mask(pts, cfg.bed_z_m, cfg.tray_margin_m)
        )
        return cls(cfg, pts, height, relief, owner, tuple(kept), on_wall)

    def lies_on(self) -> tuple[frozenset[int], ...]:
        """For each mask, the masks that lie on it (their seam with it stands higher)."""
        cfg = self.config
        n = len(self.masks)
        grown = [_grow(m, cfg.seam_px) for m in self.masks]
        boxes = [_box(m) for m in grown]
        under: list[set[int]] = [set() for _ in range(n)]
        for i in range(n):
            for j in range(i + 1, n):
                if not _boxes_meet(boxes[i], boxes[j]):
                    continue
                seam_i = self.masks[i] & grown[j]
                seam_j = self.masks[j] & grown[i]
                hi = self.height_m[seam_i]
                hj = self.height_m[seam_j]
                hi, hj = hi[np.isfinite(hi)], hj[np.isfinite(hj)]
                if hi.size < cfg.min_seam_px or hj.size < cfg.min_seam_px:
                    continue
                step = float(np.median(hj) - np.median(hi))
                if step > cfg.on_top_min_m:
                    under[i].add(j)
                elif step < -cfg.on_top_min_m:
                    under[j].add(i)
        return tuple(frozenset(s) for s in under)

    @cached_property
    def _voxels(self) -> tuple[FloatArray, NDArray[np.int32], NDArray[np.intp], NDArray[np.intp]]:
        """The relief standing ``obstacle_min_height_m`` over the bed by its own depth, one
        pixel per voxel (the first in image order): points (n, 3), owners, rows, columns;
        computed once a frame for every object's obstacles."""
        cfg = self.config
        with np.errstate(invalid="ignore"):
            keep = self.relief & (self.height_m > cfg.obstacle_min_height_m)
        vv, uu = np.nonzero(keep)
        p = self.points_base_m[vv, uu]
        if p.shape[0] == 0:
            return np.zeros((0, 3)), np.zeros(0, np.int32), vv, uu
        keys = np.floor(p / cfg.voxel_m).astype(np.int64)
        keys -= keys.min(axis=0)
        flat = np.ravel_multi_index(tuple(keys.T), tuple(int(k) + 1 for k in keys.max(axis=0)))
        first = np.sort(np.unique(flat, return_index=True)[1])
        return p[first], self.owner[vv[first], uu[first]], vv[first], uu[first]

    def obstacles_for(
        self, index: int, centre_base_m: FloatArray, own_mask: BoolArray | None = None
    ) -> tuple[FloatArray, NDArray[np.int32]]:
        """The relief's points (n, 3) outside mask ``index`` (grown by ``own_margin_px``),
        or outside ``own_mask`` (an unrecognised region's, with ``index`` -1), within
        ``neighbourhood_m`` of ``centre_base_m``, one per voxel, and the index of the
        mask each belongs to (-1: no mask)."""
        cfg = self.config
        p, owner, vv, uu = self._voxels
        keep = owner != index if index >= 0 else np.ones(len(owner), dtype=bool)
        own = self.masks[index] if 0 <= index < len(self.masks) else own_mask
        if own is not None:
            keep &= ~_grow(np.asarray(own, dtype=bool), cfg.own_margin_px)[vv, uu]
        c = np.asarray(centre_base_m, dtype=np.float64)
        keep &= np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) <= cfg.neighbourhood_m
        pts = np.ascontiguousarray(p[keep])
        ids = np.ascontiguousarray(owner[keep])
        pts.setflags(write=False)
        ids.setflags(write=False)
        return pts, ids

    def relief_points(self) -> FloatArray:
        """Every relief point that stands ``obstacle_min_height_m`` over the bed by its own
        depth, one per voxel (n, 3), read-only: where something stands on the bed now,
        recognised or not."""
        pts = np.ascontiguousarray(self._voxels[0])
        pts.setflags(write=False)
        return pts

    def unrecognised_regions(
        self,
        extra_masks: Sequence[BoolArray] = (),
        seen_xy_m: Sequence[tuple[float, float]] = (),
    ) -> tuple[Region, ...]:
        """Tool-sized parts of the relief outside every mask (and ``extra_masks``: objects
        known not to be work, a rendered stone) and off the tray's walls, largest first.
        Within ``region_keep_radius_m`` of a region an earlier look reported (``seen_xy_m``,
        its centres) a part ``region_keep_share`` as long counts as well."""
        import cv2

        cfg = self.config
        known = np.zeros(self.relief.shape, dtype=bool)
        for m in (*self.masks, *extra_masks):
            known |= np.asarray(m, dtype=bool)
        left = self.relief & ~self.on_wall & ~_grow(known, cfg.region_mask_margin_px)
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
        left_u8 = cv2.morphologyEx(left.astype(np.uint8), cv2.MORPH_OPEN, k)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(left_u8, connectivity=8)
        out: list[tuple[int, Region]] = []
        for c in range(1, n):
            area = int(stats[c, cv2.CC_STAT_AREA])
            if area < cfg.region_min_px:
                continue
            vv, uu = np.nonzero(lab == c)
            p = self.points_base_m[vv, uu]
            p = p[np.all(np.isfinite(p), axis=1)]
            if p.shape[0] < cfg.region_min_px // 2:
                continue
            (cx, cy), (a, b), _ = cv2.minAreaRect(p[:, :2].astype(np.float32))
            length, width = max(a, b), min(a, b)
            top = float(np.percentile(p[:, 2], 95.0)) - cfg.bed_z_m
            on_edge = top >= cfg.region_edge_min_top_m
            kept = length >= cfg.region_keep_share * cfg.region_min_length_m and any(
                math.hypot(cx - x, cy - y) <= cfg.region_keep_radius_m for x, y in seen_xy_m
            )
            short = length < cfg.region_min_length_m and not kept
            if short or (width < cfg.region_min_width_m and not on_edge):
                continue
            x0, y0 = int(stats[c, cv2.CC_STAT_LEFT]), int(stats[c, cv2.CC_STAT_TOP])
            box = (x0, y0, x0 + int(stats[c, cv2.CC_STAT_WIDTH]),
                   y0 + int(stats[c, cv2.CC_STAT_HEIGHT]))  # fmt: skip
            centre = (float(cx), float(cy), float(np.median(p[:, 2])))
            mask = lab == c
            mask.setflags(write=False)
            out.append((area, Region(centre, float(length), float(width), top, box, mask)))
        return tuple(r for _, r in sorted(out, key=lambda t: -t[0]))


def bed_out_of_view(
    bed_xy_m: tuple[float, float, float, float],
    top_m: float,
    intrinsics: CameraIntrinsics,
    T_base_cam: FloatArray,
    bed_z_m: float = 0.0,
    margin_px: int = 2,
) -> tuple[tuple[float, float, float], ...]:
    """The points of the bed's edge, on the bed and ``top_m`` over it (its tray walls'
    inner top edge), that the camera does not see: outside the image by ``margin_px`` or
    behind it. Empty when the whole bed is in view, so that an empty view is an empty bed.
    Each edge is sampled every 2 cm or so; the points are base-frame (m)."""
    x0, x1, y0, y1 = bed_xy_m
    nx, ny = max(int((x1 - x0) / 0.02), 1) + 1, max(int((y1 - y0) / 0.02), 1) + 1
    xs, ys = np.linspace(x0, x1, nx), np.linspace(y0, y1, ny)
    edge = np.concatenate([
        np.column_stack([xs, np.full(nx, y0)]), np.column_stack([xs, np.full(nx, y1)]),
        np.column_stack([np.full(ny, x0), ys]), np.column_stack([np.full(ny, x1), ys]),
    ])  # fmt: skip
    pts = np.concatenate([np.column_stack([edge, np.full(len(edge), bed_z_m + z)])
                          for z in (0.0, top_m)])  # fmt: skip
    in_front = transform_points(invert_T(np.asarray(T_base_cam, dtype=np.float64)), pts)[:, 2] > 0.0
    uv = project_base_points(pts, intrinsics, T_base_cam)
    w, h = intrinsics.width_px, intrinsics.height_px
    seen = (
        in_front
        & (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - 1 - margin_px)
        & (uv[:, 1] >= margin_px) & (uv[:, 1] <= h - 1 - margin_px)
    )  # fmt: skip
    return tuple((float(p[0]), float(p[1]), float(p[2])) for p in pts[~seen])


def _relief(height_m: FloatArray, cfg: HeapConfig) -> BoolArray:
    """Pixels standing between ``min_height_m`` and ``max_height_m`` over the bed, read
    from the height median-filtered over ``median_px`` (the depth's per-pixel noise, ~3
    mm at the bed, put one bed pixel in ten over 4 mm) and opened (lone pixels dropped)."""
    import cv2

    raw = np.nan_to_num(height_m, nan=0.0).astype(np.float32)
    h = np.asarray(cv2.medianBlur(raw, cfg.median_px) if cfg.median_px > 1 else raw)
    up = ((h > cfg.min_height_m) & (h < cfg.max_height_m)).astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
    return np.asarray(cv2.morphologyEx(up, cv2.MORPH_OPEN, k), dtype=bool)


def _box(mask: BoolArray) -> tuple[int, int, int, int] | None:
    vv, uu = np.nonzero(mask)
    if vv.size == 0:
        return None
    return int(uu.min()), int(vv.min()), int(uu.max()), int(vv.max())


def _boxes_meet(a: tuple[int, int, int, int] | None, b: tuple[int, int, int, int] | None) -> bool:
    if a is None or b is None:
        return False
    return not (a[2] < b[0] or b[2] < a[0] or a[3] < b[1] or b[3] < a[1])


def top_first(under: Sequence[frozenset[int]]) -> tuple[int, ...]:
    """Indices with nothing lying on them, then the rest (each group in index order); a
    cycle of "lies on" (noise) leaves its members in the second group."""
    free = tuple(i for i, s in enumerate(under) if not s)
    return free + tuple(i for i, s in enumerate(under) if s)
