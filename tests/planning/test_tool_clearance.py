"""Tests for planning.tool_clearance: the open Fin Ray's way down and closing sweep
against measured points."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planning.tool_clearance import FinRayJaws, JawBlock, jaw_clearance, sweep_clearance
from planning.tool_grasp import top_down_tcp

JAWS = FinRayJaws()
T_TCP = top_down_tcp(np.array([0.5, 0.0, 0.04]), 0.0)  # closes along base x, z down
NAMES = ("hammer k1", "wrench k2")


def blob(x: float, y: float, z: float, n: int = 6) -> NDArray[np.float64]:
    """``n`` points within 2 mm of (x, y, z), base frame."""
    rng = np.random.default_rng(1)
    return np.array([x, y, z]) + rng.uniform(-0.002, 0.002, (n, 3))


def check(points: NDArray[np.float64], ids: list[int] | None = None, open_m: float = 0.08):
    arr = None if ids is None else np.asarray(ids, dtype=np.int32)
    return jaw_clearance(T_TCP, open_m, points, arr, NAMES, JAWS, margin_m=0.005)


def test_nothing_near_is_clear() -> None:
    """No points, or points beyond the jaws, or below the fingertips: clear."""
    assert check(np.zeros((0, 3))).clear
    assert check(blob(0.5, 0.2, 0.05)).clear
    # Under the fingertips' final level (TCP z 0.04 - 0.03 = 0.01): the bed's own relief.
    assert check(blob(0.5 + 0.046, 0.0, 0.002)).clear


def test_a_neighbour_in_a_fingers_way_down_blocks_by_name() -> None:
    """Points where a finger comes down (x = open/2 + thickness/2) are a finger_path block
    named by their owner; an opening narrow enough to pass inside them is clear, one
    wide enough to pass outside closes on them."""
    pts = blob(0.5 + 0.046, 0.0, 0.03)
    c = check(pts, [0] * len(pts))
    assert c.block is JawBlock.FINGER_PATH
    assert c.blockers == ("hammer k1",)
    assert "finger_path: hammer k1" in c.text()
    assert check(pts, [0] * len(pts), open_m=0.05).clear  # fingers pass inside them
    assert check(pts, [0] * len(pts), open_m=0.11).block is JawBlock.BETWEEN_JAWS
    assert check(blob(0.5 + 0.08, 0.0, 0.03), open_m=0.08).clear


def test_something_between_the_jaws_is_caught() -> None:
    """A point between the open fingers, over the fingertips, would be closed on:
    between_jaws; unowned points are 'unrecognised'."""
    c = check(blob(0.5 + 0.02, 0.0, 0.03), None)
    assert c.block is JawBlock.BETWEEN_JAWS
    assert c.blockers == ("unrecognised",)


def test_the_gripper_body_meets_a_tall_neighbour() -> None:
    """A point high over the TCP, beside the fingers but under the wide body: body_path."""
    c = check(blob(0.5 + 0.065, 0.0, 0.11), [1] * 6, open_m=0.02)
    assert c.block is JawBlock.BODY_PATH
    assert c.blockers == ("wrench k2",)


def test_a_stray_point_or_two_is_noise() -> None:
    """Fewer than min_points inside a volume: clear."""
    assert check(blob(0.5 + 0.046, 0.0, 0.03, n=2)).clear


# -- the gripper's way to the pregrasp


def way(z_start: float, z_end: float, n: int = 40) -> NDArray[np.float64]:
    """TCP poses from x 0.2 to 0.5 (y 0), z from ``z_start`` to ``z_end``, top-down."""
    return np.array(
        [top_down_tcp(np.array([x, 0.0, z]), 0.0)
         for x, z in zip(np.linspace(0.2, 0.5, n), np.linspace(z_start, z_end, n), strict=True)]
    )  # fmt: skip


def sweep(points: NDArray[np.float64], poses: NDArray[np.float64], **kw: float):
    ids = np.zeros(len(points), dtype=np.int32)
    return sweep_clearance(poses, 0.08, points, ids, NAMES, JAWS, 0.01, **kw)


def test_a_way_over_the_heap_is_clear_and_one_through_it_is_named() -> None:
    """A neighbour 7 cm high halfway along: the fingertips passing 3 cm over it clear it;
    a way that comes down through its height meets it and names it."""
    pts = blob(0.35, 0.0, 0.07)
    assert sweep(pts, way(0.20, 0.15)).clear  # fingertips 0.17 .. 0.12
    c = sweep(pts, way(0.15, 0.08))  # fingertips at 0.35 m about 0.085: 1.5 cm over 0.07
    assert c.block is JawBlock.APPROACH
    assert c.blockers == ("hammer k1",)
    # Off to the side beyond the body's half width (3 cm + margin) the way is clear.
    assert sweep(blob(0.35, 0.06, 0.07), way(0.15, 0.08)).clear
    # The fingers' span (1 cm deep) is narrower than the body: under the body's bottom
    # (6 cm over the TCP) a point 2.5 cm to the side passes beside the fingers.
    assert sweep(blob(0.5, 0.025, 0.09), way(0.20, 0.08)).clear
    assert not sweep(blob(0.5, 0.025, 0.16), way(0.20, 0.08)).clear


def test_low_where_the_heap_is_not_known_is_below_the_floor() -> None:
    """Beyond the known radius the envelope keeps over the floor; within it the points
    decide."""
    poses = way(0.12, 0.08)
    c = sweep(np.zeros((0, 3)), poses, known_centre_xy_m=np.array([0.5, 0.0]),
              known_radius_m=0.15, floor_z_m=0.14)  # fmt: skip
    assert c.block is JawBlock.BELOW_FLOOR
    assert c.text().startswith("below_floor: ")
    assert sweep(np.zeros((0, 3)), poses, known_centre_xy_m=np.array([0.5, 0.0]),
                 known_radius_m=0.5, floor_z_m=0.14).clear  # fmt: skip
    assert sweep(np.zeros((0, 3)), way(0.30, 0.08, 80)[:30], known_centre_xy_m=np.array(
        [0.5, 0.0]), known_radius_m=0.15, floor_z_m=0.14).clear  # fmt: skip


def test_stray_points_are_noise_on_the_way_too() -> None:
    """Fewer than min_points inside the envelope do not block."""
    pts = blob(0.35, 0.0, 0.07, n=2)
    assert sweep(pts, way(0.15, 0.08)).clear
