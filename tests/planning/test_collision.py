"""Tests of planning.collision: capsule-box distances and path checks of the AUBO in a cell."""

from __future__ import annotations

import math
from typing import cast

import numpy as np
import pytest

from common.errors import PlanningError
from planning.collision import (
    AUBO_I5_LINKS,
    Box,
    CollisionConfig,
    HasLinkPoints,
    LinkModel,
    bench_collision,
    capsule_box_distance,
    check_path,
    point_box_signed_distance,
)
from planning.kinematics import AUBO_I5

ARM = cast(HasLinkPoints, AUBO_I5)
HALF = np.array([0.5, 0.5, 0.5])
TABLE = Box.axis_aligned("table", (0.3, 0.0, -0.05), (1.4, 1.4, 0.1))
BASE_ON_TABLE = CollisionConfig(clearance_m=0.02, ignore_pairs=frozenset({("base", "table")}))


def test_point_box_signed_distance() -> None:
    """Outside a corner the distance is Euclidean; inside it is minus the depth to the face."""
    pts = np.array([[1.5, 1.5, 0.0], [0.0, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, 2.0]])
    d = point_box_signed_distance(pts, HALF)
    np.testing.assert_allclose(d, [math.sqrt(2.0), -0.5, -0.1, 1.5])


@pytest.mark.parametrize(
    ("a", "b", "r", "expected"),
    [
        ((2.0, -1.0, 0.0), (2.0, 1.0, 0.0), 0.1, 1.4),  # parallel to a face
        ((1.0, 1.0, -5.0), (1.0, 1.0, 5.0), 0.0, math.sqrt(0.5)),  # passes an edge
        ((-3.0, 0.0, 0.0), (3.0, 0.0, 0.0), 0.1, -0.6),  # through the centre
        ((0.0, 0.0, 3.0), (0.0, 0.0, 2.0), 0.2, 1.3),  # end cap nearest
    ],
    ids=["face", "edge", "through", "end_cap"],
)
def test_capsule_box_analytic_cases(
    a: tuple[float, ...], b: tuple[float, ...], r: float, expected: float
) -> None:
    """Capsule-box signed distance matches hand-computed cases."""
    d = capsule_box_distance(np.array(a), np.array(b), np.array(r), np.eye(4), HALF)
    assert float(d) == pytest.approx(expected, abs=1e-5)


def test_capsule_box_matches_dense_sampling() -> None:
    """On 300 random rotated boxes and capsules the search equals a two-stage brute force."""
    rng = np.random.default_rng(3)
    n = 300
    a, b = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3))
    r = rng.uniform(0.0, 0.1, n)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = rng.uniform(-0.5, 0.5, (n, 3))
    half = rng.uniform(0.05, 0.4, (n, 3))
    d = capsule_box_distance(a, b, r, T, half)

    def brute(s: np.ndarray) -> np.ndarray:
        pts = a[:, None] + s[..., None] * (b - a)[:, None]
        local = (pts - T[:, None, :3, 3]) @ R  # row vectors: Rᵀ (p - t)
        return point_box_signed_distance(local, half[:, None])

    coarse = np.broadcast_to(np.linspace(0.0, 1.0, 2001), (n, 2001))
    s0 = coarse[0, np.argmin(brute(coarse), axis=1)]
    fine = np.clip(s0[:, None] + np.linspace(-1e-3, 1e-3, 2001), 0.0, 1.0)
    best = brute(fine).min(axis=1) - r
    assert np.all(d <= best + 1e-5)
    assert np.abs(d - best).max() < 1e-5


def test_home_pose_clear_of_table_with_base_ignored() -> None:
    """At home the AUBO keeps clearance from its table once the base-table contact is ignored."""
    rep = check_path(ARM, np.asarray(AUBO_I5.home_rad), (TABLE,), AUBO_I5_LINKS, BASE_ON_TABLE)
    assert rep.ok
    assert rep.min_distance_m > 0.02
    unignored = check_path(ARM, np.asarray(AUBO_I5.home_rad), (TABLE,), AUBO_I5_LINKS)
    assert not unignored.ok
    assert unignored.link == "base"
    assert unignored.min_distance_m < 0.0


def test_path_into_table_reports_closest_pair_and_sample() -> None:
    """A joint path that drives the gripper into the table fails at the sample where it hits."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # flange facing down
    T[:3, 3] = [0.45, 0.0, 0.35]
    q0 = AUBO_I5.ik(T).best_rad
    T[2, 3] = 0.10  # the 0.14 m gripper now reaches 4 cm into the table
    q1 = AUBO_I5.ik(T, q0).best_rad
    path = np.linspace(q0, q1, 30)
    rep = check_path(ARM, path, (TABLE,), AUBO_I5_LINKS, BASE_ON_TABLE)
    assert not rep.ok
    assert rep.box == "table"
    assert rep.link in {"tool", "wrist2", "wrist1"}
    assert rep.per_sample_min_m[0] > rep.per_sample_min_m[-1]
    assert rep.per_sample_min_m[rep.sample_index] == pytest.approx(rep.min_distance_m)
    # The tool tip really is below the table top at the worst sample.
    T = AUBO_I5.fk(path[rep.sample_index])
    tip_z = T[2, 3] + AUBO_I5_LINKS.tool_length_m * T[2, 2]
    assert min(tip_z, T[2, 3]) < 0.0 + AUBO_I5_LINKS.tool_radius_m


def test_link_model_must_match_chain() -> None:
    """A link model with the wrong number of radii is rejected."""
    with pytest.raises(PlanningError):
        check_path(ARM, np.zeros(6), (TABLE,), LinkModel(("a",), (0.1,)))
    with pytest.raises(PlanningError):
        LinkModel(("a", "b"), (0.1,))


def test_bench_collision_agrees_with_pybullet() -> None:
    """On collision-free samples the numpy distances match pybullet's closest points within 2 mm."""
    d = bench_collision(samples=30, seed=2, pybullet=True)
    assert d["numpy_us_per_sample"] > 0.0
    assert d["pybullet_us_per_sample"] > 0.0
    assert d["clear_samples"] >= 5
    assert d["max_abs_diff_clear_m"] < 2e-3


def test_segment_distances_agree_with_a_dense_search() -> None:
    """Closest distances between random segments, parallel ones and points among them,
    match a search over 401 x 401 points of each to its resolution, never above it."""
    from planning.collision import segment_segment_distance

    rng = np.random.default_rng(7)
    s = np.linspace(0.0, 1.0, 401)
    for k in range(200):
        a0, a1, b0, b1 = rng.normal(size=(4, 3))
        if k % 5 == 0:
            a1 = a0.copy()  # a point
        if k % 7 == 0:
            b1 = b0 + 0.5 * (a1 - a0)  # parallel
        pa, pb = a0 + s[:, None] * (a1 - a0), b0 + s[:, None] * (b1 - b0)
        dense = float(np.min(np.linalg.norm(pa[:, None] - pb[None], axis=-1)))
        got = float(segment_segment_distance(a0, a1, b0, b1))
        assert got <= dense + 1e-9
        assert dense - got < 5e-3
    crossing = segment_segment_distance(
        np.array([[-1.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]),
        np.array([[0.0, -1.0, 0.3]]), np.array([[0.0, 1.0, 0.3]]),
    )  # fmt: skip
    assert crossing == pytest.approx([0.3])


def test_a_held_tool_along_the_forearm_meets_it_and_a_short_one_below_the_jaws_does_not() -> None:
    """``check_held``: at the arm's home, a capsule from the TCP up to the elbow meets the
    forearm; a 10 cm tool lying in the jaws 20 cm under the flange keeps clear."""
    from planning.collision import check_held

    T_ft = np.eye(4)
    T_ft[2, 3] = 0.20
    q = np.array([0.0, -0.26, 1.75, 0.44, 1.57, 0.0])
    T_tcp = AUBO_I5.fk(q) @ T_ft
    elbow = AUBO_I5.link_points_batch(q[None])[0, 3]
    up = T_tcp[:3, :3].T @ (elbow - T_tcp[:3, 3])
    meets = check_held(AUBO_I5, q, AUBO_I5_LINKS, T_ft, ((0.0, 0.0, 0.0), tuple(up)), 0.03, 0.02)
    assert not meets.ok
    assert meets.min_distance_m < 0.0
    short = check_held(AUBO_I5, q, AUBO_I5_LINKS, T_ft, ((0.0, -0.05, 0.0), (0.0, 0.05, 0.0)),
                       0.02, 0.02)  # fmt: skip
    assert short.ok
