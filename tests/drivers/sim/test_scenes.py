"""Tests for the seeded scene specs and the pybullet scene loader of drivers.sim.scenes."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pybullet as pb
import pytest
import trimesh
from numpy.typing import NDArray

from drivers.sim.scenes import (
    GROUND_INSTANCE_ID,
    STONE_INSTANCE_BASE,
    Ballast,
    Lighting,
    ObjectKind,
    Scenario,
    SceneConfig,
    as_client,
    body_pose,
    build_scene,
    footprint_corners,
    footprint_gap_m,
    generate_scene,
    rest_poses,
    tools_off_bed,
)
from drivers.sim.tools import generate_tool

SMALL = SceneConfig(stones=(2, 3), settle_steps=360)


@dataclass(frozen=True, eq=False)
class FakeLog:
    """A straight round log (x along the axis), standing in for drivers.sim.logs."""

    mesh: trimesh.Trimesh
    mass_kg: float
    com_m: NDArray[np.float64]


def fake_log(seed: int) -> FakeLog:
    """A seeded cylinder log, 0.8–1.2 m long, 90–120 mm across, starting at x = 0."""
    rng = np.random.default_rng(seed)
    length, radius = float(rng.uniform(0.8, 1.2)), float(rng.uniform(0.045, 0.06))
    m = trimesh.creation.cylinder(radius=radius, height=length, sections=24)
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    m.apply_translation([length / 2, 0.0, 0.0])
    return FakeLog(m, 600.0 * float(m.volume), np.array([length / 2, 0.0, 0.0]))


@pytest.fixture
def client() -> Iterator[int]:
    """A fresh pybullet DIRECT client id, disconnected afterwards."""
    cid = int(pb.connect(pb.DIRECT))
    yield cid
    pb.disconnect(physicsClientId=cid)


def _rest_poses(spec: Any, **kw: Any) -> dict[int, NDArray[np.float64]]:
    cid = int(pb.connect(pb.DIRECT))
    try:
        bodies = build_scene(cid, spec, **kw)
        c = as_client(cid)
        return {i: body_pose(c, b) for i, b in bodies.items()}
    finally:
        pb.disconnect(physicsClientId=cid)


def test_same_seed_gives_the_same_spec_and_other_seeds_differ() -> None:
    """generate_scene is a pure function of its arguments."""
    a = generate_scene("tools", "B", 3, SMALL)
    b = generate_scene("tools", "B", 3, SMALL)
    c = generate_scene("tools", "B", 4, SMALL)
    assert [o.class_name for o in a.objects] == [o.class_name for o in b.objects]
    for oa, ob in zip(a.objects, b.objects, strict=True):
        assert np.array_equal(oa.T_base_obj, ob.T_base_obj)
    assert np.array_equal(a.T_base_cam, b.T_base_cam)
    assert (a.ballast, a.lighting) == (b.ballast, b.lighting)
    assert not np.array_equal(a.objects[0].T_base_obj, c.objects[0].T_base_obj)


def test_conditions_cover_all_of_table_12_and_the_three_lightings() -> None:
    """Over seeds every ballast and lighting condition is drawn; given ones are kept."""
    quick = replace(SMALL, tools_a=(1, 1), stones=(0, 0))
    specs = [generate_scene("tools", "A", s, quick) for s in range(30)]
    assert {s.ballast for s in specs} == set(Ballast)
    assert {s.lighting for s in specs} == set(Lighting)
    fixed = generate_scene("tools", "A", 1, SMALL, ballast=Ballast.WET, lighting=Lighting.SUN)
    assert (fixed.ballast, fixed.lighting) == (Ballast.WET, Lighting.SUN)


def test_scenario_a_footprints_are_well_separated() -> None:
    """Scenario A tools keep at least the configured gap between their footprints."""
    for seed in range(8):
        spec = generate_scene("tools", Scenario.A, seed, SMALL)
        assert 2 <= len(spec.objects) <= SMALL.tools_a[1]
        fps = [footprint_corners(generate_tool(o.class_name, o.seed), o.T_base_obj)
               for o in spec.objects]  # fmt: skip
        for a, b in itertools.combinations(fps, 2):
            assert footprint_gap_m(a, b) > SMALL.separation_m


def test_footprint_gap_is_negative_for_overlaps_and_positive_apart() -> None:
    """The SAT gap of two unit squares is the distance between them, negative on overlap."""
    sq = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert footprint_gap_m(sq, sq + np.array([1.5, 0.0])) == pytest.approx(0.5)
    assert footprint_gap_m(sq, sq + np.array([0.5, 0.5])) < 0.0


def test_scenario_a_tools_do_not_touch_after_settling(client: int) -> None:
    """After physics, scenario-A tools have no contact with each other."""
    spec = generate_scene("tools", "A", 2, SMALL)
    bodies = build_scene(client, spec)
    tools = [bodies[o.instance_id] for o in spec.objects]
    for a, b in itertools.combinations(tools, 2):
        assert pb.getContactPoints(a, b, physicsClientId=client) == ()


def test_scenario_b_stacks_tools_on_each_other(client: int) -> None:
    """Scenario B leaves some tool resting on another one, above the ground."""
    spec = generate_scene("tools", "B", 5, SMALL)
    bodies = build_scene(client, spec)
    tools = {o.instance_id: bodies[o.instance_id] for o in spec.objects}
    touching = [
        (i, j)
        for (i, a), (j, b) in itertools.combinations(tools.items(), 2)
        if pb.getContactPoints(a, b, physicsClientId=client)
    ]
    assert touching
    c = as_client(client)
    heights = [body_pose(c, b)[2, 3] for b in tools.values()]
    assert max(heights) > 0.01  # something lies on top of another tool


def test_scenario_b_footprints_overlap_for_many_seeds() -> None:
    """Most scenario-B scenes have overlapping tool footprints at rest (occlusion)."""
    overlapping = 0
    for seed in range(3):
        spec = generate_scene("tools", "B", seed, replace(SMALL, stones=(0, 0)))
        poses = _rest_poses(spec)
        fps = [footprint_corners(generate_tool(o.class_name, o.seed), poses[o.instance_id])
               for o in spec.objects]  # fmt: skip
        if any(footprint_gap_m(a, b) < 0 for a, b in itertools.combinations(fps, 2)):
            overlapping += 1
    assert overlapping >= 2


def test_build_is_deterministic_for_a_seed() -> None:
    """Two fresh clients settle the same scene to bit-identical rest poses."""
    spec = generate_scene("tools", "B", 8, SMALL)
    a, b = _rest_poses(spec), _rest_poses(spec)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k])


def test_build_returns_instances_with_ground_and_stones(client: int) -> None:
    """Instance ids map to distinct bodies: ground 0, targets 1..n, stones from 1001."""
    spec = generate_scene("tools", "A", 4, SMALL)
    bodies = build_scene(client, spec)
    assert bodies[GROUND_INSTANCE_ID] >= 0
    assert sorted(i for i in bodies if 0 < i < STONE_INSTANCE_BASE) == list(
        range(1, len(spec.objects) + 1)
    )
    assert sum(1 for i in bodies if i >= STONE_INSTANCE_BASE) == len(spec.distractors)
    assert len(set(bodies.values())) == len(bodies)
    assert pb.getNumBodies(physicsClientId=client) == len(bodies)


def test_settled_tools_rest_on_the_ground_inside_the_bed(client: int) -> None:
    """Settled tools are still, above the ground plane, and near the workspace."""
    spec = generate_scene("tools", "A", 6, SMALL)
    bodies = build_scene(client, spec)
    c = as_client(client)
    for o in spec.objects:
        lin, _ = c.getBaseVelocity(bodies[o.instance_id])
        assert np.linalg.norm(lin) < 0.02
        T = body_pose(c, bodies[o.instance_id])
        assert -0.005 < T[2, 3] < 0.05
        assert abs(T[0, 3] - SMALL.workspace_centre_m[0]) < 0.4
        lo = pb.getAABB(bodies[o.instance_id], physicsClientId=client)[0]
        assert lo[2] > -0.01


def test_mass_and_friction_reach_pybullet(client: int) -> None:
    """Bodies carry the tool's Table-17 mass, μ and its centre of mass."""
    spec = generate_scene("tools", "A", 7, SMALL)
    bodies = build_scene(client, spec, settle_physics=False)
    for o in spec.objects:
        tool = generate_tool(o.class_name, o.seed)
        info = pb.getDynamicsInfo(bodies[o.instance_id], -1, physicsClientId=client)
        assert info[0] == pytest.approx(tool.mass_kg)
        assert info[1] == pytest.approx(tool.friction)
        assert np.allclose(info[3], tool.com_m)
        # Unsettled, the body sits exactly at its spec pose (object frame, not COM frame).
        T = body_pose(as_client(client), bodies[o.instance_id])
        assert np.allclose(T, o.T_base_obj, atol=1e-9)


def test_camera_jitter_moves_the_camera_rigidly() -> None:
    """Camera jitter perturbs T_base_cam by about its std and keeps it a rotation."""
    base = generate_scene("tools", "A", 9, SMALL).T_base_cam
    jit = generate_scene("tools", "A", 9, replace(SMALL, camera_jitter_m=0.01,
                                                  camera_jitter_rad=0.01)).T_base_cam  # fmt: skip
    d = np.linalg.norm(jit[:3, 3] - base[:3, 3])
    assert 1e-4 < d < 0.08
    R = jit[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)
    # The nominal camera looks down at the bed.
    assert base[2, 2] < -0.9


@pytest.mark.parametrize(("scenario", "touching"), [("A", False), ("B", True)])
def test_log_scenes_lie_across_the_infeed_touching_or_apart(scenario: str, touching: bool) -> None:
    """Logs lie side by side across the infeed, touching in B and apart in A."""
    for seed in range(2):
        spec = generate_scene("logs", scenario, seed, log_factory=fake_log)
        assert 1 <= len(spec.objects) <= 4
        assert spec.logs_touching is touching
        assert all(o.kind is ObjectKind.LOG for o in spec.objects)
        cid = int(pb.connect(pb.DIRECT))
        try:
            bodies = build_scene(cid, spec, log_factory=fake_log)
            c = as_client(cid)
            poses = {o.instance_id: body_pose(c, bodies[o.instance_id]) for o in spec.objects}
            for T in poses.values():  # the log axis (object x) runs along base y
                assert abs(T[1, 0]) > 0.99
            order = sorted(poses, key=lambda i: poses[i][0, 3])
            for i, j in itertools.pairwise(order):
                pts = pb.getClosestPoints(bodies[i], bodies[j], 1.0, physicsClientId=cid)
                gap = min(p[8] for p in pts)
                assert (gap < 0.01) if touching else (gap > 0.05)
        finally:
            pb.disconnect(physicsClientId=cid)


def test_log_scene_with_the_real_log_generator(client: int) -> None:
    """The default factory builds real generated logs that settle on the infeed."""
    pytest.importorskip("drivers.sim.logs")
    spec = generate_scene("logs", "B", 1)
    assert spec.ballast is Ballast.DRY
    bodies = build_scene(client, spec)
    c = as_client(client)
    from drivers.sim.logs import generate_log

    for o in spec.objects:
        T = body_pose(c, bodies[o.instance_id])
        v = np.asarray(generate_log(o.seed).mesh.vertices) @ T[:3, :3].T + T[:3, 3]
        assert -0.005 < v[:, 2].min() < 0.01  # resting on the infeed floor
        assert abs(v[:, 0].mean() - 1.8) < 0.8


def test_unknown_cell_is_rejected() -> None:
    """A cell other than tools or logs is a ValueError."""
    with pytest.raises(ValueError, match="cell"):
        generate_scene("bricks", "A", 0)


def test_clutter_lies_off_the_tools_and_counts_as_a_distractor() -> None:
    """Twigs, bolts and scraps appear among the distractors, clear of scenario-A tools."""
    kinds = set()
    for seed in range(12):
        spec = generate_scene("tools", "A", seed, replace(SMALL, clutter=(2, 3)))
        fps = [footprint_corners(generate_tool(o.class_name, o.seed), o.T_base_obj)
               for o in spec.objects]  # fmt: skip
        for d in spec.distractors:
            assert d.instance_id >= STONE_INSTANCE_BASE
            assert not d.kind.is_target
            if d.kind is ObjectKind.CLUTTER:
                kinds.add(d.class_name)
                xy = d.T_base_obj[:2, 3]
                assert all(footprint_gap_m(np.array([xy]), fp) > 0.05 for fp in fps)
    assert kinds == {"twig", "bolt", "scrap"}


def test_a_tool_off_the_bed_is_named_and_the_seed_draws_its_next_scene() -> None:
    """``tools_off_bed`` names a tool whose centre left the bed's drop area (beside the
    arm's base, or under the ground); draw 0 is the seed's scene as before and a redraw
    another heap, whose drop here keeps every tool on the bed."""
    cfg = replace(SceneConfig(), tools_b=(6, 6))
    spec = generate_scene("tools", "B", 18301, cfg)
    assert generate_scene("tools", "B", 18301, cfg, draw=0).objects[0].seed == spec.objects[0].seed
    assert "draw" not in spec.extras
    poses = {o.instance_id: np.array(o.T_base_obj) for o in spec.objects}
    assert tools_off_bed(cfg, spec, poses) == ()
    first, second = spec.objects[0].instance_id, spec.objects[1].instance_id
    poses[first][:3, 3] = (0.06, 0.1, 0.01)  # on the robot's table
    poses[second][:3, 3] = (0.5, 0.0, -0.4)  # fell off the ground's edge
    assert tools_off_bed(cfg, spec, poses) == (first, second)
    cid = int(pb.connect(pb.DIRECT))
    try:
        settled = rest_poses(cid, build_scene(cid, spec))
    finally:
        pb.disconnect(physicsClientId=cid)
    assert tools_off_bed(cfg, spec, settled)  # this seed's drop throws one off
    again = generate_scene("tools", "B", 18301, cfg, draw=1)
    assert again.extras["draw"] == 1
    assert again.objects[0].seed != spec.objects[0].seed
    cid = int(pb.connect(pb.DIRECT))
    try:
        assert tools_off_bed(cfg, again, rest_poses(cid, build_scene(cid, again))) == ()
    finally:
        pb.disconnect(physicsClientId=cid)
