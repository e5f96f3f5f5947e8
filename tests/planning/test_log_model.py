"""Tests for the log model built from a scanned log mesh."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import PlanningError
from drivers.sim.logs import generate_log
from planning.log_model import (
    SPECIES,
    HalfLapJoint,
    LogModel,
    arc_length,
    build_log_model,
)


def _model(seed: int) -> tuple[object, LogModel]:
    g = generate_log(seed)
    m = build_log_model(
        g.log_id,
        g.scanned_mesh.vertices,
        g.species,
        g.design_joints,
        volume_m3=float(g.scanned_mesh.volume),
        centroid_m=np.asarray(g.scanned_mesh.center_mass),
    )
    return g, m


@pytest.fixture(scope="module")
def pairs():
    return [_model(seed) for seed in (0, 1, 4)]


def _dist_to_polyline(p: np.ndarray, line: np.ndarray) -> float:
    a, b = line[:-1], line[1:]
    d = b - a
    t = np.clip(np.sum((p - a) * d, axis=1) / np.sum(d * d, axis=1), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * d - p, axis=1)))


def test_centre_line_follows_the_true_axis(pairs):
    """Away from the end faces the fitted centre line is within 3 mm of the true one."""
    for g, m in pairs:
        s = arc_length(g.centreline_m)
        inner = (s > 0.05) & (s < s[-1] - 0.05)
        err = [_dist_to_polyline(p, m.centreline_m) for p in g.centreline_m[inner]]
        assert max(err) < 0.003


def test_radius_and_length_match_the_log(pairs):
    """Local radius is within 1.5 mm and the length within 3 cm of the truth."""
    for g, m in pairs:
        s_true = arc_length(g.centreline_m)
        inner = (s_true > 0.05) & (s_true < s_true[-1] - 0.05)
        r_fit = m.radius_at(s_true[inner])
        assert np.max(np.abs(r_fit - g.radii_m[inner])) < 0.0015
        assert m.length_m == pytest.approx(g.length_m, abs=0.03)
        assert m.mass_kg == pytest.approx(g.mass_kg, rel=0.03)


def test_every_branch_stub_is_found(pairs):
    """Each generated branch stub has a detected knot within 2 cm, flagged as a stub."""
    n_stubs = 0
    for g, m in pairs:
        for k in g.knots:
            if not k.is_branch_stub:
                continue
            n_stubs += 1
            d = [np.linalg.norm(k.position_m - mk.position_m) for mk in m.knots]
            i = int(np.argmin(d))
            assert d[i] < 0.02
            assert m.knots[i].is_branch_stub
    assert n_stubs >= 3


def test_smooth_bark_gives_no_knots():
    """A log without knots or stubs yields no detections from bark and scan noise alone."""
    from drivers.sim.logs import LogGeneratorConfig

    g = generate_log(5, config=LogGeneratorConfig(n_knots_range=(0, 0), n_stubs_range=(0, 0)))
    m = build_log_model(g.log_id, g.scanned_mesh.vertices, g.species, g.design_joints)
    assert m.knots == ()


def test_json_round_trip(pairs):
    """A model survives to_json/from_json with identical arrays and joints."""
    _, m = pairs[0]
    m2 = LogModel.from_json(m.to_json())
    assert np.array_equal(m2.centreline_m, m.centreline_m)
    assert np.array_equal(m2.radii_m, m.radii_m)
    assert m2.design_joints == m.design_joints
    assert m2.species == m.species
    assert len(m2.knots) == len(m.knots)
    assert np.allclose(m2.surface_points_m, m.surface_points_m, atol=1e-5)
    assert not m2.centreline_m.flags.writeable


def test_malformed_json_raises_planning_error():
    """Garbage or incomplete records raise PlanningError."""
    with pytest.raises(PlanningError):
        LogModel.from_json("{not json")
    with pytest.raises(PlanningError):
        LogModel.from_json('{"log_id": "x"}')


def test_joint_frame_points_out_of_the_pocket(pairs):
    """The pocket frame sits on the surface, z radial toward the cutter, x along the axis."""
    _, m = pairs[1]
    for j in m.design_joints:
        T = m.T_log_joint(j)
        c = m.point_at(j.s_m)
        radial = T[:3, 3] - c
        assert np.linalg.norm(radial) == pytest.approx(float(m.radius_at(j.s_m)), abs=1e-9)
        assert np.allclose(radial / np.linalg.norm(radial), T[:3, 2], atol=1e-9)
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
        assert abs(T[0, 0]) > 0.95


def test_bad_inputs_are_rejected():
    """Too few points or a joint deeper than 50 mm break the contract."""
    sp = SPECIES["pine"]
    with pytest.raises(PlanningError):
        build_log_model("x", np.zeros((10, 3)), sp, ())
    g = generate_log(0)
    deep = (HalfLapJoint(0.5, 0.0, 0.06, 0.1, 0.15),)
    with pytest.raises(PlanningError):
        build_log_model("x", g.scanned_mesh.vertices, sp, deep)
