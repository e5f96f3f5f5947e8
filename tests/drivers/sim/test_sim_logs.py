"""Tests for the seeded log generator of the simulated log-milling cell."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from drivers.sim.logs import SPECIES, LogGeneratorConfig, generate_log
from planning.log_model import MAX_JOINT_DEPTH_M, arc_length, section_frames


@pytest.fixture(scope="module")
def logs():
    return [generate_log(seed) for seed in range(4)]


def test_same_seed_gives_identical_meshes():
    """Two calls with the same seed produce byte-identical true and scanned meshes."""
    a, b = generate_log(7), generate_log(7)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.scanned_mesh.vertices, b.scanned_mesh.vertices)
    assert a.design_joints == b.design_joints
    assert a.log_id == b.log_id


def test_different_seeds_give_different_logs():
    """Different seeds give different geometry."""
    a, b = generate_log(1), generate_log(2)
    assert a.mesh.vertices.shape != b.mesh.vertices.shape or not np.allclose(
        a.mesh.vertices, b.mesh.vertices
    )


def test_meshes_are_watertight_with_outward_normals(logs):
    """True and scanned meshes are closed, consistently wound and enclose positive volume."""
    for g in logs:
        for m in (g.mesh, g.scanned_mesh):
            assert m.is_watertight
            assert m.is_winding_consistent
            assert m.volume > 0


def test_dimensions_within_ranges(logs):
    """Length is 0.8–1.5 m and the diameter is around 10 cm."""
    cfg = LogGeneratorConfig()
    for g in logs:
        extent_x = g.mesh.bounds[1, 0] - g.mesh.bounds[0, 0]
        assert cfg.length_range_m[0] - 1e-9 <= extent_x <= cfg.length_range_m[1] + 0.07
        assert 0.035 < float(np.median(g.radii_m)) < 0.07
        assert np.allclose(g.centreline_m[0], 0.0)
        assert g.radii_m.shape == (len(g.centreline_m),)


def test_centre_line_is_curved(logs):
    """The centre line bows away from the chord by millimetres to centimetres."""
    for g in logs:
        off = np.linalg.norm(g.centreline_m[:, 1:], axis=1).max()
        assert 0.005 < off < 0.08


def test_diameter_varies_along_the_log(logs):
    """The local radius is not constant along the log."""
    for g in logs:
        assert g.radii_m.max() - g.radii_m.min() > 1e-3


def test_knots_and_stubs_stand_out_of_the_surface(logs):
    """Mesh vertices near each stub tip lie beyond the local mean radius by ~its length."""
    found_stub = False
    for g in logs:
        s = arc_length(g.centreline_m)
        for k in g.knots:
            tip = k.position_m + k.length_m * k.direction
            d = np.linalg.norm(g.mesh.vertices - tip, axis=1).min()
            assert d < 0.006
            if k.is_branch_stub:
                found_stub = True
                i = int(np.argmin(np.abs(g.centreline_m[:, 0] - k.position_m[0])))
                r_tip = np.linalg.norm(tip - g.centreline_m[i])
                assert r_tip > g.radii_m[i] + 0.015
        assert len(s) == len(g.centreline_m)
    assert found_stub


def test_bark_makes_the_surface_rough(logs):
    """Vertex distances to the centre line scatter around the mean radius (bark furrows)."""
    g = logs[0]
    ring = g.mesh.vertices[96 * 50 : 96 * 51]
    i = int(np.argmin(np.abs(g.centreline_m[:, 0] - ring[:, 0].mean())))
    r = np.linalg.norm(ring - g.centreline_m[i], axis=1)
    assert 2e-4 < r.std() < 0.01


def test_scan_is_resampled_with_millimetre_noise(logs):
    """The scan has its own tessellation and lies within a few mm of the true surface."""
    g = logs[1]
    assert len(g.scanned_mesh.vertices) != len(g.mesh.vertices)
    pts = g.scanned_mesh.vertices[:-2:300]
    _, dist, _ = trimesh.proximity.closest_point_naive(g.mesh, pts)
    assert 0.0003 < float(np.median(dist)) < 0.002
    assert float(np.percentile(dist, 99)) < 0.006


def test_design_joints_are_valid_half_laps(logs):
    """Joints lie inside the log, are separated, not deeper than 50 mm or the radius."""
    for g in logs:
        s_total = g.length_m
        assert len(g.design_joints) >= 2
        for j in g.design_joints:
            assert 0.1 * s_total < j.s_m < 0.9 * s_total
            assert 0 < j.depth_m <= MAX_JOINT_DEPTH_M
            assert j.length_m > 2 * float(np.interp(j.s_m, arc_length(g.centreline_m), g.radii_m))
        ss = [j.s_m for j in g.design_joints]
        assert ss == sorted(ss)
        assert np.all(np.diff(ss) > 0.1)


def test_mass_and_com_follow_species_density(logs):
    """Mass is volume times density and the centre of mass lies inside the log span."""
    for g in logs:
        assert g.mass_kg == pytest.approx(g.mesh.volume * g.species.density_kg_m3)
        assert 0.2 * g.length_m < g.com_m[0] < 0.8 * g.length_m


def test_species_is_selectable_and_feeds_in_paper_range():
    """An explicit species is honoured; every feed is 400–500 mm/min."""
    g = generate_log(3, species="larch")
    assert g.species.name == "larch"
    assert g.log_id.endswith("larch")
    for sp in SPECIES.values():
        assert 400.0 <= sp.feed_mm_min <= 500.0


def test_unknown_species_is_rejected():
    """An unknown species name raises the planning contract error."""
    from common.errors import PlanningError

    with pytest.raises(PlanningError):
        generate_log(0, species="balsa")


def test_section_frames_are_orthonormal(logs):
    """The section frame used for joint angles is orthonormal along the centre line."""
    t, n1, n2 = section_frames(logs[0].centreline_m)
    for a, b in ((t, n1), (t, n2), (n1, n2)):
        assert np.allclose(np.sum(a * b, axis=1), 0.0, atol=1e-9)
    assert np.allclose(np.linalg.norm(n2, axis=1), 1.0)


def test_design_joints_open_sideways_or_down():
    """Every pocket's normal points at least 90° away from the log frame's +z (up as the
    scene lays the log; 1° of slack for the bowed centre line), while with no clearance
    some pockets open upward."""
    anywhere = LogGeneratorConfig(joint_top_clearance_rad=0.0)
    up = []
    for seed in range(12):
        for config in (None, anywhere):
            g = generate_log(seed, config=config)
            _, n1, n2 = section_frames(g.centreline_m)
            s = arc_length(g.centreline_m)
            for joint in g.design_joints:
                k = int(np.argmin(np.abs(s - joint.s_m)))
                normal = np.cos(joint.angle_rad) * n1[k] + np.sin(joint.angle_rad) * n2[k]
                if config is None:
                    assert normal[2] <= np.sin(np.radians(1.0)), (seed, joint)
                else:
                    up.append(normal[2])
    assert max(up) > 0.5


def test_joint_clearance_changes_only_the_design():
    """The pocket clearance leaves meshes, knots and joint positions as they were."""
    a = generate_log(3)
    b = generate_log(3, config=LogGeneratorConfig(joint_top_clearance_rad=0.0))
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.scanned_mesh.vertices, b.scanned_mesh.vertices)
    assert [j.s_m for j in a.design_joints] == [j.s_m for j in b.design_joints]
    assert [j.angle_rad for j in a.design_joints] != [j.angle_rad for j in b.design_joints]
