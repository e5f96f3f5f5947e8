"""The cell services on synthetic inputs: tool localisation, grasp stations, tool plans,
and the model source's weights check."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cells.perception import ToolPerceptionConfig
from cells.tool_planner import ToolPlanner, ToolPlannerConfig
from common.errors import ConfigError, PerceptionError
from controller.config import load_config
from controller.wiring import load_detector
from perception.heap import TrayWalls
from perception.localize import BedConfig, tool_pose_on_bed, visible_centroid
from planning.tool_clearance import FinRayJaws, jaw_clearance
from planning.tool_grasp import grasp_stations, top_down_tcp
from states.services import CellPlan, Outline, Seen, Target

ROOT = Path(__file__).resolve().parents[2]


def _box_points(yaw: float, length: float, width: float, height: float) -> np.ndarray:
    """Top-surface and silhouette samples of a box lying on the bed at (0.5, 0.1)."""
    u = np.linspace(-length / 2, length / 2, 60)
    v = np.linspace(-width / 2, width / 2, 12)
    uu, vv = np.meshgrid(u, v)
    c, s = math.cos(yaw), math.sin(yaw)
    x = 0.5 + c * uu - s * vv
    y = 0.1 + s * uu + c * vv
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, height)])


def test_tool_pose_on_bed_finds_axis_extent_and_height() -> None:
    """A 200 x 40 x 30 mm box at 30° is found at its centre with its yaw and extent."""
    pts = _box_points(math.radians(30.0), 0.20, 0.04, 0.03)
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, _, _ = found
    yaw = math.degrees(math.atan2(T[1, 0], T[0, 0])) % 180.0
    assert yaw == pytest.approx(30.0, abs=1.0)
    assert extent[0] == pytest.approx(0.20, abs=0.01)
    assert extent[1] == pytest.approx(0.04, abs=0.005)
    assert extent[2] == pytest.approx(0.03, abs=1e-6)
    np.testing.assert_allclose(T[:3, 3], (0.5, 0.1, 0.015), atol=0.005)


def test_tool_pose_on_bed_needs_points_above_the_bed() -> None:
    """Points on the bed itself are no tool."""
    pts = _box_points(0.0, 0.2, 0.04, 0.001)
    assert tool_pose_on_bed(pts, pts, BedConfig()) is None


def test_grasp_station_moves_off_a_head_too_wide_for_the_gripper() -> None:
    """A hammer-like T: the preferred station on the 110 mm head moves to the 25 mm handle."""
    handle = _box_points(0.0, 0.20, 0.025, 0.02)
    head = _box_points(0.0, 0.04, 0.11, 0.03)
    head[:, 0] += 0.10
    pts = np.vstack([handle, head])
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.1, 0.0)
    found = next(iter(grasp_stations(pts, T, 0.24, 0.10, (0.012, 0.095))), None)
    assert found is not None
    x, _, width = found
    assert x < 0.08
    assert width == pytest.approx(0.025, abs=0.004)
    assert visible_centroid(pts, 0.0)[0] > 0.5  # the heavier head pulls the centroid


def _bar_plan(label: str, **config: Any) -> tuple[ToolPlanner, Any]:
    """The planner with the five bins (and ``config``), and its plan for a 25 mm bar of
    class ``label`` lying reachable on the bed."""
    bins = {
        "drill": (-0.33, 0.56, 0.12), "hammer": (-0.56, 0.33, 0.12), "pliers": (-0.65, 0.0, 0.12),
        "screwdriver": (-0.56, -0.33, 0.12), "wrench": (-0.33, -0.56, 0.12)}  # fmt: skip
    planner = ToolPlanner(ToolPlannerConfig(bins_base_m=bins, **config))
    pts = _box_points(0.3, 0.18, 0.025, 0.025)
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, sil, depth = found
    target = Target("7", label, 1.0, T, extent,
                    Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0)))  # fmt: skip
    plan = planner.plan(target, {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)})
    assert plan.ok, plan.reason
    return planner, plan


def test_tool_planner_plans_pick_lift_and_bin() -> None:
    """A reachable screwdriver gets approach, lift and carry segments and a width band;
    the carry is one move, ending where the jaws open (no descent after it: the cell's
    release height is its carry height)."""
    planner, plan = _bar_plan("screwdriver")
    assert [s.path.label for s in plan.approach] == ["pregrasp:7"]
    assert [s.path.label for s in plan.descend] == ["grasp:7"]
    assert [s.path.label for s in plan.carry] == ["carry:7"]
    assert planner.config.release_height_m == planner.config.carry_height_m
    assert plan.grasp is not None
    g = plan.grasp
    assert (
        g.expected_width_m - g.width_tolerance_m < 0.025 < g.expected_width_m + g.width_tolerance_m
    )
    assert g.open_width_m == pytest.approx(0.025 + 0.03, abs=0.002)  # width + open_margin_m


def test_a_retried_job_grips_away_from_where_it_failed_before() -> None:
    """A job whose last attempt failed gripping the bar at its middle (the descent
    blocked, or the grip slipping in the hold) plans its next grasp 3 cm or more from
    there, and says so; a grasp point tried everywhere is the first station again."""
    planner, plan = _bar_plan("screwdriver")
    first = np.asarray(plan.meta["grasp_xy_m"])
    assert plan.meta["tried_elsewhere"] == 0
    pts = _box_points(0.3, 0.18, 0.025, 0.025)
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, sil, depth = found
    target = Target("7", "screwdriver", 1.0, T, extent,
                    Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0)),
                    tried_grasps_base_m=((float(first[0]), float(first[1])),))  # fmt: skip
    q = {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)}
    again = planner.plan(target, q)
    assert again.ok, again.reason
    assert again.meta["tried_elsewhere"] == 1
    moved = float(np.linalg.norm(np.asarray(again.meta["grasp_xy_m"]) - first))
    assert moved >= planner.config.retry_gap_m
    everywhere = replace(planner.config, retry_gap_m=1.0)
    assert ToolPlanner(everywhere).plan(target, q).meta["grasp_xy_m"] == plan.meta["grasp_xy_m"]


def _bar_beside(offset_m: float) -> tuple[ToolPlanner, Target]:
    """The bar of ``_bar_plan`` with a second one lying parallel, ``offset_m`` to its side
    (centre to centre), as measured points of another object."""
    planner, _ = _bar_plan("screwdriver")
    pts = _box_points(0.3, 0.18, 0.025, 0.025)
    T, extent, sil, depth = tool_pose_on_bed(pts, pts, BedConfig())  # type: ignore[misc]
    side = np.array([-math.sin(0.3), math.cos(0.3), 0.0]) * offset_m
    other = _box_points(0.3, 0.18, 0.025, 0.025) + side
    seen = Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0),
                obstacles_base_m=other, obstacle_ids=np.zeros(len(other), dtype=np.int32),
                obstacle_names=("wrench 8",))  # fmt: skip
    return planner, Target("7", "screwdriver", 1.0, T, extent, seen)


def test_the_jaws_open_only_as_wide_as_the_neighbours_allow() -> None:
    """A neighbour 70 mm to the side (its edge 57 mm away): fully open, a finger would come
    down on it; the plan opens to 80 mm, whose fingers pass with the margin."""
    planner, target = _bar_beside(0.070)
    planner = ToolPlanner(replace(planner.config, open_margin_m=0.1))  # would open 0.12
    assert planner.grasp_blocked(target) == ""
    plan = planner.plan(target, {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)})
    assert plan.ok, plan.reason
    assert plan.grasp is not None
    assert plan.grasp.open_width_m == pytest.approx(0.08)
    assert plan.meta["open_width_m"] == pytest.approx(0.08)


def test_a_tool_with_no_room_for_a_finger_beside_it_is_blocked_by_name() -> None:
    """A neighbour 35 mm to the side leaves a 10 mm gap, less than a finger: no station
    clears it; the reason names the neighbour and the plan is a collision_risk."""
    planner, target = _bar_beside(0.035)
    why = planner.grasp_blocked(target)
    assert "wrench 8" in why
    assert "finger_path" in why
    plan = planner.plan(target, {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)})
    assert not plan.ok
    assert plan.cause is not None
    assert plan.cause.value == "collision_risk"
    assert "wrench 8" in plan.reason


def test_a_blocked_tool_taken_as_least_blocked_is_gripped_where_its_jaws_meet_fewest() -> None:
    """The same 10 mm gap, the target flagged as taken with nothing clear in the heap
    (``Target.least_blocked``): the plan grips at the station and opening whose jaws
    meet the fewest of the neighbour's points, and says how many that is."""
    planner, target = _bar_beside(0.035)
    points = planner.blocked_points(target)
    assert points is not None
    assert points > 0
    q = {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)}
    plan = planner.plan(replace(target, least_blocked=True), q)
    assert plan.ok, plan.reason
    assert plan.grasp is not None
    seen = target.seen
    assert seen.obstacles_base_m is not None
    yaw_close = math.atan2(target.T_base_obj[1, 0], target.T_base_obj[0, 0]) + math.pi / 2
    T_tcp = top_down_tcp(np.array([*plan.meta["grasp_xy_m"], plan.meta["tcp_z_m"]]), yaw_close)
    cfg = planner.config
    jaws = FinRayJaws(pad_below_tcp_m=cfg.pad_below_tcp_m)
    met = jaw_clearance(T_tcp, plan.grasp.open_width_m, seen.obstacles_base_m,
                        seen.obstacle_ids, seen.obstacle_names, jaws, cfg.heap_margin_m,
                        cfg.heap_min_points)  # fmt: skip
    assert met.points == points
    _, clear = _bar_beside(0.070)
    assert planner.blocked_points(clear) == 0


def test_a_tool_lying_on_another_is_gripped_above_it() -> None:
    """A bar lying on a 25 mm tool (its points under and beside the bar): the pads' lower
    edge comes down no lower than 5 mm over that tool's top, and still bites into the bar;
    the same bar with nothing under or near it is gripped at its centre height."""
    planner, _ = _bar_plan("screwdriver")
    pts = _box_points(0.3, 0.18, 0.025, 0.025) + np.array([0.0, 0.0, 0.025])
    T, extent, sil, depth = tool_pose_on_bed(pts, pts, BedConfig())  # type: ignore[misc]
    under = _box_points(0.3, 0.18, 0.025, 0.025)
    under = under[np.abs(under[:, 0] - 0.3) > 0.04]  # only its ends show beside the bar
    seen = Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0),
                obstacles_base_m=under, obstacle_ids=np.zeros(len(under), dtype=np.int32),
                obstacle_names=("wrench 8",), under=("wrench 8",))  # fmt: skip
    q = {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)}
    on_top = planner.plan(Target("7", "screwdriver", 1.0, T, extent, seen), q)
    bare = replace(seen, under=(), obstacles_base_m=None, obstacle_ids=None, obstacle_names=())
    alone = planner.plan(Target("7", "screwdriver", 1.0, T, extent, bare), q)
    assert on_top.ok, on_top.reason
    assert alone.ok, alone.reason
    cfg = planner.config
    z_top = top_z(on_top) - cfg.pad_below_tcp_m
    z_alone = top_z(alone) - cfg.pad_below_tcp_m
    top_under = float(np.sort(under[:, 2])[-cfg.heap_min_points])
    assert z_top >= top_under + cfg.heap_margin_m - 1e-6
    assert z_top <= T[2, 3] + extent[2] / 2 - cfg.min_bite_m + 1e-6
    assert z_alone < top_under


def test_at_a_station_off_the_middle_the_pads_reach_below_the_tools_own_top_there() -> None:
    """A drill-like tool: a body 130 mm across and 120 mm high (no station: wider than
    the jaws) and a 30 mm handle 30 mm high. Its centre height is the body's (60 mm): a
    TCP there leaves the pads (30 mm below it) at the handle's top, closing on nothing.
    The plan grips the handle with the pads ``grip_depth_m`` below its top."""
    planner, _ = _bar_plan("drill")
    body = _box_points(0.0, 0.10, 0.13, 0.12)
    body[:, 0] -= 0.07
    handle = _box_points(0.0, 0.14, 0.03, 0.03)
    handle[:, 0] += 0.05
    pts = np.vstack([body, handle])
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, sil, depth = found
    assert T[2, 3] > 0.05  # the whole tool's centre height
    target = Target("7", "drill", 1.0, T, extent,
                    Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0)))  # fmt: skip
    plan = planner.plan(target, {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)})
    assert plan.ok, plan.reason
    cfg = planner.config
    pads_low = top_z(plan) - cfg.pad_below_tcp_m
    assert pads_low <= 0.03 - cfg.grip_depth_m + 1e-6
    assert pads_low >= cfg.bed_z_m + cfg.bed_clearance_m - 1e-6
    # The plan says where the TCP closes and how high the tool stands there.
    assert plan.meta["tcp_z_m"] == pytest.approx(top_z(plan), abs=1e-3)
    assert plan.meta["local_top_m"] == pytest.approx(0.03, abs=0.004)


def top_z(plan: CellPlan) -> float:
    """The TCP's height at the end of the plan's descent (where the jaws close)."""
    from planning.kinematics import AUBO_I5

    q = np.asarray(plan.descend[-1].path.waypoints_rad[-1])
    T_tcp = AUBO_I5.fk(q) @ ToolPlanner(ToolPlannerConfig())._T_ft
    return float(T_tcp[2, 3])


def test_drops_into_is_true_only_over_the_tools_own_bin() -> None:
    """The carry's last waypoint lies over the class's bin (a tool let go there lands in
    it); the lift's top, another class's bin and another arm's role do not."""
    planner, plan = _bar_plan("wrench")
    over_bin = plan.carry[-1].path.waypoints_rad[-1]
    lift_top = plan.lift[-1].path.waypoints_rad[-1]
    assert planner.drops_into("wrench", "picker", over_bin)
    assert not planner.drops_into("wrench", "picker", lift_top)
    assert not planner.drops_into("drill", "picker", over_bin)
    assert not planner.drops_into("wrench", "milling", over_bin)


def test_drops_into_reads_the_bins_opening_not_a_radius() -> None:
    """With the bin's opening known (0.38 x 0.14 m, turned to face the robot), a TCP 8 cm
    along the bin from its centre is over it (a 5 cm radius said no), 6 cm across it is
    not (within 3 cm of the wall)."""
    from planning.kinematics import AUBO_I5, invert_se3

    planner, plan = _bar_plan("wrench")
    centre = np.array([-0.33, -0.56])
    yaw = math.atan2(centre[1], centre[0])
    open_planner = ToolPlanner(
        replace(planner.config, bin_openings_m={"wrench": (0.19, 0.07, yaw)})
    )
    q_over = np.asarray(plan.carry[-1].path.waypoints_rad[-1])
    T_ft = open_planner._T_ft

    def q_at(along: float, across: float) -> tuple[float, ...]:
        T = AUBO_I5.fk(q_over) @ T_ft
        T[:2, 3] = (
            centre
            + along * np.array([math.cos(yaw), math.sin(yaw)])
            + across * np.array([-math.sin(yaw), math.cos(yaw)])
        )
        ik = AUBO_I5.ik(T @ invert_se3(T_ft), q_over)
        assert ik.ok
        return tuple(float(v) for v in ik.best_rad)

    assert open_planner.drops_into("wrench", "picker", q_at(0.08, 0.0))
    assert not planner.drops_into("wrench", "picker", q_at(0.08, 0.0))
    assert not open_planner.drops_into("wrench", "picker", q_at(0.0, 0.06))
    assert open_planner.drops_into("wrench", "picker", q_at(0.0, 0.03))


@pytest.mark.parametrize(("off_centre_m", "ends", "lands_in"),
                         [(0.0, True, True), (0.12, False, True), (0.12, True, False)])  # fmt: skip
def test_a_long_tool_is_in_its_bin_only_when_its_ends_come_down_inside_the_opening(
    off_centre_m: float, ends: bool, lands_in: bool
) -> None:
    """A 0.30 m tool held along the bin's long side (an opening of 0.38 x 0.14 m), the TCP
    over the bin's centre: gripped at its middle its ends come down 15 cm either side,
    inside the opening. Gripped 12 cm off its middle, its centre still comes down inside
    (as the TCP alone said), but one end 27 cm out, on the rim: it tips out, and it is
    not in (B79 27303: a drill so held was booked done and lay on the floor)."""
    from planning.kinematics import AUBO_I5, invert_se3

    planner, plan = _bar_plan("wrench")
    centre = np.array([-0.33, -0.56])
    yaw = math.atan2(centre[1], centre[0])
    p_ = ToolPlanner(replace(planner.config, bin_openings_m={"wrench": (0.19, 0.07, yaw)}))
    q_over = np.asarray(plan.carry[-1].path.waypoints_rad[-1])
    T = AUBO_I5.fk(q_over) @ p_._T_ft
    T[:2, 3] = centre
    ik = AUBO_I5.ik(T @ invert_se3(p_._T_ft), q_over)
    assert ik.ok
    q = tuple(float(v) for v in ik.best_rad)
    R = (AUBO_I5.fk(np.asarray(q)) @ p_._T_ft)[:3, :3]
    radial = R.T @ np.array([math.cos(yaw), math.sin(yaw), 0.0])  # the bin's long side

    def at(d: float) -> tuple[float, float, float]:
        x, y, z = d * radial
        return (float(x), float(y), float(z))

    middle = at(off_centre_m)
    tips = (at(off_centre_m - 0.15), at(off_centre_m + 0.15)) if ends else ()
    assert p_.drops_into("wrench", "picker", q, None, middle, tips) is lands_in


def test_a_tool_lost_while_the_arm_moves_lands_where_it_flies_to() -> None:
    """A tool lost 12 cm short of its bin's opening (beyond the wall margin) while the
    TCP moves toward the bin at 0.8 m/s flies into it (0.22 m above the rim: 0.21 s of
    fall, 17 cm on); lost there with the arm still, or moving away, it does not."""
    from planning.kinematics import AUBO_I5, invert_se3

    planner, plan = _bar_plan("wrench")
    centre = np.array([-0.33, -0.56])
    yaw = math.atan2(centre[1], centre[0])
    radial = np.array([math.cos(yaw), math.sin(yaw)])
    p_ = ToolPlanner(replace(planner.config, bin_openings_m={"wrench": (0.19, 0.07, yaw)}))
    q_over = np.asarray(plan.carry[-1].path.waypoints_rad[-1])
    T = AUBO_I5.fk(q_over) @ p_._T_ft
    T[:2, 3] = centre - 0.31 * radial  # 12 cm outside the opening's near end
    ik = AUBO_I5.ik(T @ invert_se3(p_._T_ft), q_over)
    assert ik.ok
    q = np.asarray(ik.best_rad)

    def tcp(qq: np.ndarray) -> np.ndarray:
        return (AUBO_I5.fk(qq) @ p_._T_ft)[:3, 3]

    J = np.column_stack([(tcp(q + 1e-6 * e) - tcp(q)) / 1e-6 for e in np.eye(6)])
    toward = np.linalg.lstsq(J, np.array([*(0.8 * radial), 0.0]), rcond=None)[0]
    qt = tuple(float(v) for v in q)
    assert p_.drops_into("wrench", "picker", qt, tuple(float(v) for v in toward))
    assert not p_.drops_into("wrench", "picker", qt, (0.0,) * 6)
    assert not p_.drops_into("wrench", "picker", qt)
    assert not p_.drops_into("wrench", "picker", qt, tuple(float(-v) for v in toward))


def test_a_tool_held_at_start_up_is_carried_up_and_on_to_its_bin() -> None:
    """From wherever the arm stopped with a tool in the jaws: straight up, then over the
    class's bin, slowly (the grip force is not known); no approach."""
    from planning.kinematics import AUBO_I5

    bins = {"drill": (-0.33, 0.56, 0.12), "hammer": (-0.56, 0.33, 0.12),
            "pliers": (-0.65, 0.0, 0.12), "screwdriver": (-0.56, -0.33, 0.12),
            "wrench": (-0.33, -0.56, 0.12)}  # fmt: skip
    cfg = ToolPlannerConfig(bins_base_m=bins)
    planner = ToolPlanner(cfg)
    q0 = (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)
    plan = planner.resume_transfer("hammer", {"picker": q0})
    assert plan.ok, plan.reason
    assert plan.approach == ()
    assert plan.lift == ()
    assert plan.grasp is not None
    labels = [s.path.label for s in plan.carry]
    assert labels == ["retreat", "carry:resume"]
    z0 = AUBO_I5.fk(np.asarray(q0))[2, 3]
    z_up = AUBO_I5.fk(np.asarray(plan.carry[0].path.waypoints_rad[-1]))[2, 3]
    assert z_up == pytest.approx(z0 + cfg.retreat_m, abs=2e-3)
    end = AUBO_I5.fk(np.asarray(plan.carry[-1].path.waypoints_rad[-1]))  # top-down: the
    assert np.linalg.norm(end[:2, 3] - np.asarray(bins["hammer"][:2])) < 0.05  # flange over the TCP
    assert all(s.path.max_accel_scale == pytest.approx(cfg.min_accel_scale) for s in plan.carry[1:])
    refused = planner.resume_transfer("anvil", {"picker": q0})
    assert not refused.ok
    assert "anvil" in refused.reason


def test_a_relief_outline_bounds_the_held_width_from_above_only() -> None:
    """The same screwdriver seen through a box-only detector's depth relief (which a stone
    beside it widens to 60 mm): the grasp check accepts the 25 mm the jaws will hold, but
    still nothing wider than the outline allows."""
    planner = ToolPlanner(ToolPlannerConfig())
    pts = np.vstack([_box_points(0.3, 0.18, 0.025, 0.025), _box_points(0.3, 0.03, 0.06, 0.008)])
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, sil, depth = found
    com = visible_centroid(depth, 0.0)
    seen = {}
    for outline in ("mask", "relief"):
        target = Target("7", "screwdriver", 1.0, T, extent, Seen(sil, com, Outline(outline)))
        plan = planner.plan(target, {"picker": planner.config.home_rad})
        assert plan.ok, plan.reason
        g = plan.grasp
        assert g is not None
        seen[outline] = (g.expected_width_m - g.width_tolerance_m,
                         g.expected_width_m + g.width_tolerance_m)  # fmt: skip
    assert seen["mask"][0] > 0.025  # the outline's width: 25 mm would be coordinate drift
    assert seen["relief"][0] == pytest.approx(planner.config.width_range_m[0])
    assert seen["relief"][1] == pytest.approx(seen["mask"][1])


def test_a_relief_wider_than_the_range_everywhere_is_tried_at_full_opening() -> None:
    """A 100 mm relief (a tool with its neighbour joined to it) has no station in the
    95 mm range: a rendered mask of that width is refused, a relief is grasped where it
    is narrowest, with the jaws fully open."""
    pts = _box_points(0.0, 0.2, 0.10, 0.03)
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, sil, _ = found
    planner = ToolPlanner(ToolPlannerConfig())
    for outline, ok in (("mask", False), ("relief", True)):
        target = Target("1", "hammer", 1.0, T, extent, Seen(sil, outline=Outline(outline)))
        plan = planner.plan(target, {})
        assert plan.ok is ok, plan.reason
    assert plan.grasp is not None
    assert plan.grasp.open_width_m == pytest.approx(0.12)


def test_tool_planner_refuses_a_tool_without_a_graspable_station() -> None:
    """A 150 mm wide object has no station within the gripper's range: ik_unreachable."""
    pts = _box_points(0.0, 0.2, 0.15, 0.03)
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, sil, _ = found
    plan = ToolPlanner(ToolPlannerConfig()).plan(
        Target("1", "drill", 1.0, T, extent, Seen(points_base_m=sil)), {}
    )
    assert not plan.ok
    assert "no station" in plan.reason


def test_model_source_without_weights_is_a_config_error(tmp_path: Path) -> None:
    """``perception.source = "model"`` names the missing weights file."""
    cfg = load_config(ROOT / "config" / "tool_sorting.toml")
    cfg = replace(cfg, perception=replace(cfg.perception, source="model",
                                          weights=tmp_path / "none.pt"))  # fmt: skip
    with pytest.raises(ConfigError, match=r"perception\.weights"):
        load_detector(cfg)


def test_real_tool_cell_needs_the_model_source(tmp_path: Path) -> None:
    """A real run with ground-truth perception stops at the config, before any device."""
    from controller.wiring import build_real_services

    cfg = load_config(ROOT / "config" / "tool_sorting.toml")
    cfg = replace(cfg, perception=replace(cfg.perception, source="ground_truth"))
    with pytest.raises(ConfigError, match=r"perception\.source"):
        build_real_services(cfg, tmp_path, None)


_BINS = {
    "drill": (-0.33, 0.56, 0.12), "hammer": (-0.56, 0.33, 0.12), "pliers": (-0.65, 0.0, 0.12),
    "screwdriver": (-0.56, -0.33, 0.12), "wrench": (-0.33, -0.56, 0.12),
}  # fmt: skip


def _driver_timing(q_from: Any, seg: Any, rated: Any) -> Any:
    """A segment timed as the AUBO driver streams it (``drivers.aubo.servo``)."""
    from planning.trajectory import MotionLimits, time_move

    ss, acc = seg.path.max_speed_scale, seg.path.max_accel_scale
    lim = MotionLimits(
        tuple(v * ss for v in rated.max_velocity_rad_s),
        tuple(a * acc for a in rated.max_acceleration_rad_s2),
        tuple(j * acc**1.5 for j in rated.max_jerk_rad_s3),
    )
    path = np.vstack([q_from, seg.path.waypoints_rad])
    return time_move(path, lim, 0.005, free=seg.path.free)[1]


def test_the_approach_from_the_bin_is_a_free_move_that_never_dips_under_the_pregrasp() -> None:
    """From over the bin the approach passes its via point above the pregrasp as a free
    move (each joint at its own limits): faster than following the spline through the
    same points, and the TCP never lower than the pregrasp it ends at, nor ever off the
    curve the collision check looked at."""
    from planning.kinematics import AUBO_I5
    from planning.trajectory import AUBO_I5_MOTION_LIMITS, path_geometry, time_move, time_path

    for label in ("screwdriver", "pliers"):
        planner, plan = _bar_plan(label, low_approach=False)
        (approach,) = plan.approach
        assert approach.path.free
        assert not plan.descend[0].path.free
        assert not plan.lift[0].path.free
        path = np.vstack([plan.carry[-1].path.waypoints_rad[-1], approach.path.waypoints_rad])
        assert len(path) == 3  # over the bin, the via point, the pregrasp
        dur, s = time_move(path, AUBO_I5_MOTION_LIMITS, 0.005, free=True)
        assert dur < 0.9 * time_path(path, AUBO_I5_MOTION_LIMITS, 0.005)[0]
        z = (AUBO_I5.fk_batch(s.q_rad) @ planner._T_ft)[:, 2, 3]
        assert z.min() >= z[-1] - 1e-4
        geo = path_geometry(path, 0.05, free=True, limits=AUBO_I5_MOTION_LIMITS)
        gaps = np.linalg.norm(s.q_rad[:, None, :] - geo[None, :, :], axis=2).min(axis=1)
        assert gaps.max() < 0.05


def test_the_approach_runs_on_into_the_descent_never_under_the_pregrasp_before_it() -> None:
    """The plan's approach goes on into its descent (``JointPath.then``, no stop at the
    pregrasp): timed from over the bin as the driver streams it, quicker than stopping
    there, the TCP no lower than the pregrasp until it passes it and straight down
    after; the collision check looked at that curve. Switched off, the approach stops."""
    from planning.kinematics import AUBO_I5
    from planning.robots import AUBO_I5_LIMITS
    from planning.trajectory import (
        AUBO_I5_MOTION_LIMITS,
        MotionLimits,
        time_move,
        time_path,
        time_through,
    )

    lim = AUBO_I5_MOTION_LIMITS
    for label in ("screwdriver", "pliers"):
        planner, plan = _bar_plan(label, low_approach=False)
        (approach,) = plan.approach
        down = approach.path.then
        assert down == plan.descend[0].path
        assert approach.path.then_gate is None  # the Approach gives it the jaws' opening
        free = np.vstack([plan.carry[-1].path.waypoints_rad[-1], approach.path.waypoints_rad])
        line = np.vstack([approach.path.waypoints_rad[-1:], down.waypoints_rad])
        slow = MotionLimits(
            tuple(v * down.max_speed_scale for v in lim.max_velocity_rad_s),
            lim.max_acceleration_rad_s2,
            lim.max_jerk_rad_s3,
        )
        move = time_through(free, line, lim, slow, 0.005)
        assert move is not None
        stop_s = time_move(free, lim, 0.005, free=True)[0] + time_path(line, slow, 0.005)[0]
        assert move.duration_s < stop_s - 0.1
        # Inside the rated limits as blended: the free part at full speed, the descent at
        # its own scale, every joint's acceleration and its range all the way.
        j, qd = move.join_index, np.abs(move.sampled.qd_rad_s)
        assert np.all(qd[:j] <= np.asarray(lim.max_velocity_rad_s) + 1e-6)
        assert np.all(qd[j:] <= np.asarray(slow.max_velocity_rad_s) + 1e-6)
        qdd = np.abs(move.sampled.qdd_rad_s2)
        assert np.all(qdd <= np.asarray(lim.max_acceleration_rad_s2) + 1e-6)
        assert np.all(move.sampled.q_rad >= np.asarray(AUBO_I5_LIMITS.lower_rad))
        assert np.all(move.sampled.q_rad <= np.asarray(AUBO_I5_LIMITS.upper_rad))
        p = (AUBO_I5.fk_batch(move.sampled.q_rad) @ planner._T_ft)[:, :3, 3]
        z_pre = (AUBO_I5.fk(free[-1]) @ planner._T_ft)[2, 3]
        assert p[: move.join_index, 2].min() >= z_pre - 1e-3
        assert np.abs(p[move.join_index :, :2] - p[-1, :2]).max() < 1e-3
    _, stopping = _bar_plan("pliers", pass_pregrasp=False)
    assert stopping.approach[0].path.then is None


def test_the_approach_comes_down_over_the_bed_only_where_the_heap_clears_the_gripper() -> None:
    """From over a bin, with nothing else on the bed, the approach swings straight in to
    the pregrasp (no via point), quicker than through the transit pose; the gripper's
    envelope on that way (as the driver moves it, on into the descent) keeps clear of
    the target's own top. With a tall neighbour under that way, the check names it and
    the approach goes through a via point instead, over it."""
    from planning.kinematics import AUBO_I5
    from planning.tool_clearance import FinRayJaws, sweep_clearance
    from planning.trajectory import AUBO_I5_MOTION_LIMITS, MotionLimits, time_through

    planner, high = _bar_plan("screwdriver", low_approach=False)
    q_bin = high.carry[-1].path.waypoints_rad[-1]
    pts = _box_points(0.3, 0.18, 0.025, 0.025)
    T, extent, sil, depth = tool_pose_on_bed(pts, pts, BedConfig())  # type: ignore[misc]

    def plan_from_bin(seen: Seen, **config: Any) -> CellPlan:
        p = ToolPlanner(replace(planner.config, low_approach=True, **config))
        plan = p.plan(Target("7", "screwdriver", 1.0, T, extent, seen),
                      {"picker": tuple(q_bin)})  # fmt: skip
        assert plan.ok, plan.reason
        return plan

    lim = AUBO_I5_MOTION_LIMITS

    def way(plan: CellPlan) -> tuple[float, np.ndarray]:
        """The approach's duration to the end of the descent, and its TCP poses to the
        pregrasp, as the driver streams it."""
        path = plan.approach[0].path
        assert path.then is not None
        slow = MotionLimits(tuple(v * path.then.max_speed_scale for v in lim.max_velocity_rad_s),
                            lim.max_acceleration_rad_s2, lim.max_jerk_rad_s3)  # fmt: skip
        move = time_through(np.vstack([q_bin, path.waypoints_rad]),
                            np.vstack([path.waypoints_rad[-1:], path.then.waypoints_rad]),
                            lim, slow, 0.002)  # fmt: skip
        assert move is not None
        q = move.sampled.q_rad[: move.join_index]
        return move.duration_s, AUBO_I5.fk_batch(q) @ planner._T_ft

    bare = Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0))
    low = plan_from_bin(bare)
    assert len(low.approach[0].path.waypoints_rad) == 1
    assert low.meta["approach_over_m"] is None
    t_low, T_way = way(low)
    t_high, _ = way(plan_from_bin(bare, low_transit_heights_m=()))
    assert t_low < t_high - 0.2
    top = np.array(sil)
    top[:, 2] = T[2, 3] + extent[2] / 2
    assert sweep_clearance(T_way, 0.12, top, None, (), FinRayJaws(), 0.01).clear
    # A neighbour standing 2 cm under the TCP's height where the way passes 10 cm
    # short of the target (1 cm over the fingertips there).
    P = T_way[:, :3, 3]
    d = np.hypot(P[:, 0] - T[0, 3], P[:, 1] - T[1, 3])
    at = P[int(np.argmin(np.abs(d - 0.10)))]
    block = _box_points(0.0, 0.04, 0.04, at[2] - 0.02) + np.array([at[0] - 0.5, at[1] - 0.1, 0])
    seen = replace(bare, obstacles_base_m=block, obstacle_ids=np.zeros(len(block), np.int32),
                   obstacle_names=("drill 9",))  # fmt: skip
    over = plan_from_bin(seen)
    assert any("approach: drill 9" in c for c in over.meta["approach_checks"])
    assert len(over.approach[0].path.waypoints_rad) == 2
    assert over.meta["approach_over_m"] == pytest.approx(0.25, abs=1e-3)  # the transit pose
    assert t_low < way(over)[0]


@pytest.mark.parametrize("label", ["drill", "screwdriver", "hammer"])
def test_every_planned_move_keeps_the_rated_limits_and_the_grip_bound(label: str) -> None:
    """Each move of a plan, timed as the driver streams it (one motion through all its
    waypoints in the rated limits at the path's scales), keeps every joint inside its
    range and its speed and acceleration limits; the loaded moves' TCP acceleration,
    measured along that timing, stays below what the grip holds (4 μ F_n / m - g over
    the margin: paper 001 Eq. 9)."""
    from planning.kinematics import AUBO_I5
    from planning.robots import AUBO_I5_LIMITS
    from planning.trajectory import AUBO_I5_MOTION_LIMITS, joint_speeds_ok, tcp_acceleration_m_s2

    planner, plan = _bar_plan(label)
    assert plan.grasp is not None
    bound = planner.grip_accel_bound_m_s2(label, plan.grasp.force_n)
    q = np.array((0.0, -0.26, 1.75, 0.44, 1.57, 0.0))
    loaded = [*plan.lift, *plan.carry]
    for seg in (*plan.approach, *plan.descend, *loaded):
        sampled = _driver_timing(q, seg, AUBO_I5_MOTION_LIMITS)
        assert joint_speeds_ok(sampled, AUBO_I5_MOTION_LIMITS), seg.path.label
        assert np.all(sampled.q_rad >= np.asarray(AUBO_I5_LIMITS.lower_rad))
        assert np.all(sampled.q_rad <= np.asarray(AUBO_I5_LIMITS.upper_rad))
        if seg in loaded:
            acc = tcp_acceleration_m_s2(AUBO_I5, sampled, planner._T_ft)
            assert acc.max() <= bound * 1.01, (seg.path.label, acc.max(), bound)
        q = np.asarray(seg.path.waypoints_rad[-1])


def test_a_loaded_move_is_slowed_in_time_only_as_far_as_its_grip_asks() -> None:
    """The same carry: a grip that holds 2 m/s² gets a slower move whose TCP peak is
    under 2 m/s² (speed x k, acceleration x k²); an unbounded grip the full speed; the
    bound is (4 μ F / m - g) / hold_margin, and the grip's force under 1 / hold_force_margin
    of what it holds (the drill at 15 N: 15.33 / 1.35 - 9.81 = 1.55 m/s², not 5.52 / 2.0;
    a pliers at 10 N keeps (4 μ F / m - g) / 2: its weight takes little of its grip)."""
    planner, plan = _bar_plan("screwdriver")
    q_from = np.asarray(plan.lift[-1].path.waypoints_rad[-1])
    q_path = np.asarray(plan.carry[0].path.waypoints_rad)
    free = planner.loaded_timing(q_from, q_path, 1.0, math.inf)
    assert free.speed_scale == 1.0
    assert free.accel_scale == 1.0
    assert free.peak_tcp_accel_m_s2 > 2.0
    weak = planner.loaded_timing(q_from, q_path, 1.0, 2.0)
    assert weak.speed_scale < 1.0
    assert weak.accel_scale == pytest.approx(weak.speed_scale**2)
    assert weak.peak_tcp_accel_m_s2 <= 2.0 * 1.001
    a_total = 4 * 0.46 * 15.0 / 1.80
    assert planner.grip_accel_bound_m_s2("drill", 15.0) == pytest.approx(a_total / 1.35 - 9.81)
    pliers = planner._grasp_cfg.classes["pliers"]
    a_total = 4 * pliers.mu * 10.0 / pliers.mass_kg
    assert planner.grip_accel_bound_m_s2("pliers", 10.0) == pytest.approx((a_total - 9.81) / 2)
    assert planner.grip_accel_bound_m_s2("no-such-tool", 1.0) == math.inf


def test_box_height_mask_keeps_the_tool_not_the_bed_the_arm_or_a_stone() -> None:
    """A depth image of a flat bed with a 20 mm bar, a 5 px stone and the arm (0.4 m up)
    inside the detector's box: the mask is the bar, filled over a depth hole."""
    from cells.perception import box_height_mask
    from drivers.base import CameraIntrinsics, RGBDFrame

    K = CameraIntrinsics(200, 160, 300.0, 300.0, 100.0, 80.0, (0.0,) * 5)
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down
    T_base_cam[2, 3] = 1.0  # 1 m above the bed
    depth = np.full((160, 200), 1.0)
    depth[70:90, 40:160] = 0.98  # the bar: 20 mm tall
    depth[78:81, 90:93] = 0.0  # a hole on its shiny top
    depth[40:45, 60:65] = 0.99  # a small stone, 10 mm
    depth[20:30, 150:190] = 0.6  # the arm, 0.4 m above the bed
    frame = RGBDFrame(np.zeros((160, 200, 3), np.uint8), depth.astype(np.float32), K, 0.0, 0)
    mask = box_height_mask(frame, (30.0, 10.0, 195.0, 100.0), T_base_cam, 0.0, 0.004, 0.15)
    assert mask is not None
    expected = np.zeros_like(mask)
    expected[70:90, 40:160] = True
    assert np.array_equal(mask, expected)
    flat = RGBDFrame(frame.rgb, np.full((160, 200), 1.0, np.float32), K, 0.0, 0)
    assert box_height_mask(flat, (30.0, 10.0, 195.0, 100.0), T_base_cam, 0.0, 0.004, 0.15) is None


def test_each_cell_loads_its_own_shipped_model() -> None:
    """Without ``perception.weights`` the tool cell gets the tool detector, not the first
    file in the folder (the log segmenter sorts first)."""
    from controller.wiring import SHIPPED_WEIGHTS

    cfg = load_config(ROOT / "config" / "tool_sorting.toml")
    det = load_detector(replace(cfg, perception=replace(cfg.perception, weights=None)))
    assert SHIPPED_WEIGHTS["tools"] == "ra-yolo-n-seg-tools.pt"
    assert set(det.class_names) == {"drill", "hammer", "pliers", "screwdriver", "wrench"}


class _BedCamera:
    """A camera 0.8 m over the bed looking straight down at a 25 mm tall bar; counts frames."""

    name = "bed"

    def __init__(self) -> None:
        from drivers.base import CameraIntrinsics

        self.K = CameraIntrinsics(160, 120, 150.0, 150.0, 80.0, 60.0)
        self.captured = 0

    def connect(self, timeout_s: float) -> None:
        """Nothing to open."""

    def close(self) -> None:
        """Nothing to close."""

    def intrinsics(self) -> Any:
        """The pinhole model."""
        return self.K

    def capture(self, timeout_s: float) -> Any:
        from drivers.base import RGBDFrame

        depth = np.full((120, 160), 0.8, dtype=np.float32)
        depth[55:65, 40:120] = 0.775  # a bar 25 mm above the bed
        self.captured += 1
        rgb = np.zeros((120, 160, 3), dtype=np.uint8)
        return RGBDFrame(rgb, depth, self.K, float(self.captured), self.captured)


class _ShyDetector:
    """Finds the bar from the ``n``-th frame on (a score near the threshold)."""

    def __init__(self, n: int, score: float = 0.45) -> None:
        self.n, self.calls, self.score = n, 0, score

    def detect(self, rgb: np.ndarray) -> list[Any]:
        from perception.infer import Detection2D

        self.calls += 1
        if self.calls < self.n:
            return []
        return [Detection2D(3, "screwdriver", self.score, (38.0, 53.0, 122.0, 67.0))]


def test_an_empty_looking_bed_is_looked_at_again_before_it_counts_as_empty() -> None:
    """No detection in a frame is not yet an empty bed: up to ``empty_confirm_frames``
    frames are taken; the third finds the tool. An empty bed costs exactly that many."""
    from cells.perception import CellPerception

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    for n, expect_targets, expect_frames in ((3, 1, 3), (9, 0, 3), (1, 1, 1)):
        cam, det = _BedCamera(), _ShyDetector(n)
        cfg = ToolPerceptionConfig(min_score=0.3, min_points=20, empty_confirm_frames=3)
        perception = CellPerception(cam, T_base_cam, "model", ("screwdriver",), cfg, det)
        p = perception.perceive("tools", 5.0)
        assert (len(p.targets), p.frames_used, cam.captured) == (
            expect_targets, expect_frames, expect_frames,
        )  # fmt: skip
        if expect_targets:
            assert p.targets[0].label == "screwdriver"
            assert p.targets[0].seen.outline == "relief"
    # Under ``min_score`` a detection counts only where nothing scores above it, and only
    # down to ``min_score_when_empty``.
    cfg = ToolPerceptionConfig(min_score=0.3, min_points=20, min_score_when_empty=0.25)
    for score, expect_targets, expect_frames in ((0.27, 1, 1), (0.22, 0, 3)):
        cam, det = _BedCamera(), _ShyDetector(1, score)
        p = CellPerception(cam, T_base_cam, "model", ("screwdriver",), cfg, det).perceive(
            "tools", 5.0
        )
        assert (len(p.targets), p.frames_used) == (expect_targets, expect_frames)


class _TwoMindedDetector:
    """The bar twice (as a pliers and, scored higher, a wrench), and a second object
    beside it whose box overlaps the bar's a little."""

    def __init__(self, masks: bool) -> None:
        self.masks = masks

    def detect(self, rgb: np.ndarray) -> list[Any]:
        from perception.infer import Detection2D

        bar = np.zeros(rgb.shape[:2], dtype=bool)
        bar[55:65, 40:120] = True
        part = bar.copy()
        part[:, 100:] = False  # three quarters of the bar, its box the bar's left end
        return [
            Detection2D(2, "pliers", 0.55, (38.0, 53.0, 102.0, 67.0), part if self.masks else None),
            Detection2D(4, "wrench", 0.62, (38.0, 53.0, 122.0, 67.0), bar if self.masks else None),
        ]


def test_one_object_seen_as_two_classes_is_one_target_of_the_higher_score() -> None:
    """The segmenter's NMS keeps boxes of different classes apart, so one tool it is
    unsure of came out twice (B25 scene 11604): masks that are mostly one object give one
    target, the higher-scored class; with a box-only model the same holds for the two
    reliefs. Masks that overlap less stay two targets."""
    from cells.perception import CellPerception, one_per_object

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    cfg = ToolPerceptionConfig(min_score=0.3, min_points=20)
    for masks in (True, False):
        p = CellPerception(_BedCamera(), T_base_cam, "model", ("pliers", "wrench"), cfg,
                           _TwoMindedDetector(masks)).perceive("tools", 5.0)  # fmt: skip
        assert [(t.label, t.key) for t in p.targets] == [("wrench", "f1d1")]
    a = np.zeros((10, 10), dtype=bool)
    b = a.copy()
    a[:, :6] = True
    b[:, 4:] = True  # 2 of b's 6 columns lie in a
    rows = [("k1", "pliers", 0.5, a, Outline.MASK), ("k2", "wrench", 0.6, b, Outline.MASK)]
    assert [r[0] for r in one_per_object(rows, 0.7)] == ["k1", "k2"]
    assert [r[0] for r in one_per_object(rows, 0.3)] == ["k2"]


class _NoisyCamera(_BedCamera):
    """``_BedCamera`` with frame-to-frame depth noise; fails from frame ``fail_from`` on."""

    def __init__(self, fail_from: int = 99) -> None:
        super().__init__()
        self.fail_from = fail_from
        self.depths: list[np.ndarray] = []

    def capture(self, timeout_s: float) -> Any:
        from common.errors import DriverTimeout

        if self.captured + 1 >= self.fail_from:
            raise DriverTimeout("no frame", "bed", timeout_s)
        f = super().capture(timeout_s)
        noise = np.random.default_rng(self.captured).normal(0.0, 0.01, f.depth_m.shape)
        depth = (f.depth_m + noise).astype(np.float32)
        self.depths.append(depth)
        return replace(f, depth_m=depth)


def test_logs_are_looked_at_over_several_frames_of_depth() -> None:
    """The log localiser gets one frame whose depth is the mean of ``log_depth_frames``
    frames (noise down by their root); a camera that fails after the first frame cuts
    the average short instead of failing the look."""
    from cells.perception import CellPerception

    seen: list[Any] = []

    def localiser(frame: Any, T_base_cam: Any) -> tuple[list[Target], str]:
        seen.append(frame)
        return [], ""

    T = np.eye(4)
    for fail_from, frames in ((99, 6), (3, 2)):
        cam = _NoisyCamera(fail_from)
        p = CellPerception(cam, T, "ground_truth", (), log_localiser=localiser).perceive(
            "logs", 5.0
        )
        assert p.frames_used == frames
        np.testing.assert_allclose(seen[-1].depth_m, np.mean(cam.depths, axis=0), atol=1e-6)
    bed = slice(0, 50)  # rows of bare bed at 0.8 m
    one_frame = float(np.std(cam.depths[0][bed] - 0.8))
    assert float(np.std(seen[0].depth_m[bed] - 0.8)) < 0.5 * one_frame  # 1/sqrt(6) = 0.41
    with pytest.raises(PerceptionError, match="log_depth_frames"):
        CellPerception(cam, T, "ground_truth", (), log_localiser=localiser, log_depth_frames=0)


def test_picks_take_the_forward_ik_branch_from_the_park_pose() -> None:
    """A drill at (0.35, 0.24) planned with the arm parked at A1 = -90°: the pick faces
    the bed (A1 within 1.2 rad of the target's bearing), not the over-the-shoulder branch
    (A1 -160°, shoulder past vertical) that lies nearer the park pose in joint space and
    swept the upper arm through the tools."""
    planner = ToolPlanner(ToolPlannerConfig())
    pts = _box_points(-2.22, 0.33, 0.08, 0.066)
    pts[:, :2] += np.array([0.35, 0.24]) - np.array([0.5, 0.1])
    found = tool_pose_on_bed(pts, pts, BedConfig())
    assert found is not None
    T, extent, sil, depth = found
    target = Target("1", "drill", 0.9, T, extent,
                    Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0)))  # fmt: skip
    plan = planner.plan(target, {"picker": planner.config.home_rad})
    assert plan.ok, plan.reason
    for q in plan.approach[0].path.waypoints_rad:
        assert abs(q[0] - math.atan2(0.24, 0.35)) < 1.2
        assert q[1] < 1.0  # the shoulder leans toward the bed, not back over the base


def test_rendered_stack_the_upper_tool_is_picked_first_and_the_lower_waits() -> None:
    """A hammer dropped across a screwdriver on the simulated bed: ground-truth masks and
    measured depth say the hammer lies on the screwdriver, the hammer comes first, and the
    screwdriver's obstacles hold the hammer's points by name."""
    import pybullet as pb

    from cells.perception import CellPerception
    from drivers.sim.camera import SimCamera, SimCameraConfig
    from drivers.sim.scenes import SceneConfig, build_scene, generate_scene
    from drivers.sim.tools import T_from_xyz_rpy
    from planning.tool_grasp import TOOL_CLASSES
    from states.perceive import pick_order

    spec = generate_scene("tools", "A", 6, SceneConfig(tools_a=(2, 2), stones=(0, 0),
                                                       clutter=(0, 0)))  # fmt: skip
    low, high = spec.objects
    assert (low.class_name, high.class_name) == ("screwdriver", "hammer")
    spec = replace(spec, objects=(
        replace(low, T_base_obj=T_from_xyz_rpy((0.45, 0.0, 0.03), (0.0, 0.0, 0.0))),
        replace(high, T_base_obj=T_from_xyz_rpy((0.45, 0.0, 0.10), (0.0, 0.0, math.pi / 2))),
    ))  # fmt: skip
    cid = int(pb.connect(pb.DIRECT))
    try:
        bodies = build_scene(cid, spec)
        cam = SimCamera(SimCameraConfig(), cid, spec, bodies)
        cam.connect(timeout_s=1.0)
        frame = cam.capture(timeout_s=60.0)
    finally:
        pb.disconnect(physicsClientId=cid)

    class _Still:
        def capture(self, timeout_s: float) -> Any:
            return frame

    perception = CellPerception(_Still(), spec.T_base_cam, "ground_truth", TOOL_CLASSES,  # type: ignore[arg-type]
                                ToolPerceptionConfig())  # fmt: skip
    percept = perception.perceive("tools", 5.0)
    by_key = {t.key: t for t in percept.targets}
    lo, hi = by_key[str(low.instance_id)], by_key[str(high.instance_id)]
    assert lo.seen.under == (f"hammer {high.instance_id}",)
    assert hi.seen.under == ()
    assert [t.key for t in pick_order(percept.targets)] == [hi.key, lo.key]
    assert lo.seen.obstacles_base_m is not None
    assert lo.seen.obstacle_ids is not None
    hammer = lo.seen.obstacle_names.index(f"hammer {high.instance_id}")
    assert int((lo.seen.obstacle_ids == hammer).sum()) > 50
    assert percept.unrecognised == ()


def test_a_tool_on_the_robots_table_beside_its_base_gets_no_grasp() -> None:
    """A bar lying across the line 0.2 m from the arm's base (the robot's table ends and
    the bed begins there) is gripped at a station beyond it; one lying wholly inside is
    ik_unreachable, the reason saying where, and no neighbour's fault."""
    q = {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)}

    def bar_at(x: float, length: float) -> Target:
        pts = _box_points(0.0, length, 0.025, 0.025) + np.array([x - 0.5, -0.1, 0.0])
        T, extent, sil, depth = tool_pose_on_bed(pts, pts, BedConfig())  # type: ignore[misc]
        return Target("3", "screwdriver", 1.0, T, extent,
                      Seen(points_base_m=sil, com_base_m=visible_centroid(depth, 0.0)))  # fmt: skip

    planner = ToolPlanner(ToolPlannerConfig())
    across = planner.plan(bar_at(0.20, 0.22), q)
    assert across.ok, across.reason
    assert math.hypot(*across.meta["grasp_xy_m"]) >= planner.config.min_reach_m
    inside = bar_at(0.12, 0.08)
    plan = planner.plan(inside, q)
    assert not plan.ok
    assert plan.cause is not None
    assert plan.cause.value == "ik_unreachable"
    assert "robot's table" in plan.reason
    assert "0.20 m" in plan.reason
    assert planner.grasp_blocked(inside) == ""


class _ThinBarCamera(_BedCamera):
    """The bed with a thin bar (5 mm, 0.21 x 0.045 m) on it and 3 mm of depth noise per
    frame (the simulated D435's at the bed), seeded by ``seed``: a thin wrench the
    detector does not see."""

    def __init__(self, seed: int) -> None:
        super().__init__()
        self.seed = seed

    def capture(self, timeout_s: float) -> Any:
        f = super().capture(timeout_s)
        depth = np.full((120, 160), 0.8, dtype=np.float64)
        depth[56:65, 40:80] = 0.795
        noise = np.random.default_rng(self.seed + self.captured).normal(0.0, 0.003, depth.shape)
        return replace(f, depth_m=(depth + noise).astype(np.float32))


class _BlindDetector:
    def detect(self, rgb: np.ndarray) -> list[Any]:
        return []


def test_an_empty_looking_bed_is_judged_on_the_mean_depth_of_its_frames() -> None:
    """Nothing detected: whether the bed is empty is read from the relief of the mean
    depth of every frame looked at. Over 20 seeded looks, four frames' mean finds the
    thin bar in every one; one frame's relief alone is too broken in a third of them
    (13 of 20 when measured; A34 scene 21703 ended in Done with a thin wrench left)."""
    from cells.perception import CellPerception

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    found = {}
    for frames in (1, 4):
        cfg = ToolPerceptionConfig(min_score=0.3, min_points=20, empty_confirm_frames=frames)
        n = 0
        for seed in range(0, 400, 20):
            cam = _ThinBarCamera(seed)
            p = CellPerception(cam, T_base_cam, "model", ("wrench",), cfg,
                               _BlindDetector()).perceive("tools", 5.0)  # fmt: skip
            assert (p.targets, p.frames_used) == ((), frames)
            n += bool(p.unrecognised)
        found[frames] = n
    assert found[4] == 20
    assert found[1] <= 15


class _ScrewdriverCamera(_BedCamera):
    """The bed with a block 25 mm high that no detector names: by default a bar 0.26 x
    0.032 m (50 x 6 pixels), a screwdriver's size."""

    def __init__(self, rows: int = 6, cols: int = 50) -> None:
        super().__init__()
        self.rows, self.cols = rows, cols

    def capture(self, timeout_s: float) -> Any:
        f = super().capture(timeout_s)
        depth = np.full((120, 160), 0.8, dtype=np.float32)
        depth[60 - self.rows // 2 : 60 + self.rows - self.rows // 2,
              80 - self.cols // 2 : 80 + self.cols - self.cols // 2] = 0.775  # fmt: skip
        return replace(f, depth_m=depth)


def test_relief_shaped_like_stones_side_by_side_is_reported_but_not_offered() -> None:
    """0.13 x 0.075 m of relief (two ballast stones touching): reported, so the run does
    not end in Done, but not offered as an unknown target to pick and weigh."""
    from cells.perception import CellPerception

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    cfg = ToolPerceptionConfig(min_score=0.3, min_points=20, empty_confirm_frames=1)
    p = CellPerception(_ScrewdriverCamera(14, 25), T_base_cam, "model", ("wrench",), cfg,
                       _BlindDetector()).perceive("tools", 5.0)  # fmt: skip
    assert len(p.unrecognised) == 1
    assert p.unknown == ()


def test_relief_no_detection_names_is_an_unknown_target_gripped_as_the_heaviest_class() -> None:
    """Nothing detected, a tool-sized relief: the percept reports it (the run does not end
    in Done) and localises it as an ``unknown`` target with a relief outline, which the
    planner grips and carries as a drill (the heaviest class: its force and timing hold
    any tool) with the score gate not applied."""
    from cells.perception import CellPerception
    from states.services import UNKNOWN_LABEL

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    cfg = ToolPerceptionConfig(min_score=0.3, min_points=20, empty_confirm_frames=1)
    p = CellPerception(_ScrewdriverCamera(), T_base_cam, "model", ("wrench",), cfg,
                       _BlindDetector()).perceive("tools", 5.0)  # fmt: skip
    assert p.targets == ()
    assert len(p.unrecognised) == 1
    assert [t.label for t in p.unknown] == [UNKNOWN_LABEL]
    (t,) = p.unknown
    assert t.score == 0.0
    assert t.seen.outline is Outline.RELIEF
    assert t.p_base_m[:2] == pytest.approx((0.5, 0.0), abs=0.02)
    assert max(t.extent_m[:2]) == pytest.approx(0.26, abs=0.03)
    q = {"picker": (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)}
    plan = ToolPlanner(ToolPlannerConfig()).plan(t, q)
    assert plan.ok, plan.reason
    assert plan.meta["planned_as"] == "drill"
    assert plan.carry


@pytest.mark.parametrize("off_middle_m", [0.0, 0.08])
def test_a_carry_redirected_to_another_bin_puts_the_tools_centre_over_it(
    off_middle_m: float,
) -> None:
    """B79 27309: a screwdriver seen as a wrench, gripped off its middle, weighed at the
    lift and sent on to the screwdriver bin with the TCP over the bin's centre; its end
    landed on the rim and it bounced out onto the floor. The plan says where the tool's
    centre sits in the jaws (``meta["centre_tcp_m"]``, as its own carry uses it), and a
    recarry given it puts that centre, not the TCP, over the new bin's centre."""
    from planning.kinematics import AUBO_I5

    planner, plan = _bar_plan("wrench")
    assert plan.centre_tcp_m == pytest.approx((0.0, 0.0, plan.centre_tcp_m[2]), abs=1e-3)
    # Its ends lie half its length (0.18 m) either side, along the TCP's y, across the
    # jaws' closing (``drops_into`` reads them).
    ends = sorted(plan.ends_tcp_m, key=lambda e: e[1])
    assert ends == [pytest.approx((0.0, y, plan.centre_tcp_m[2]), abs=1e-3) for y in (-0.09, 0.09)]
    assert plan.grasp is not None
    centre = (off_middle_m, 0.0, plan.centre_tcp_m[2])  # gripped this far off its middle
    lift_top = plan.lift[-1].path.waypoints_rad[-1]
    carry = planner.recarry("screwdriver", "picker", lift_top, plan.grasp.force_n, centre)
    assert carry
    T = AUBO_I5.fk(np.asarray(carry[-1].path.waypoints_rad[-1])) @ planner._T_ft
    tool_xy = (T[:3, :3] @ np.asarray(centre) + T[:3, 3])[:2]
    bin_xy = np.array([-0.56, -0.33])
    assert tool_xy == pytest.approx(bin_xy, abs=0.005)
    assert float(np.linalg.norm(T[:2, 3] - bin_xy)) == pytest.approx(off_middle_m, abs=0.005)


class _TrayCamera(_BedCamera):
    """The bar of ``_BedCamera`` with its end against a tray's wall, 40 mm high (pixels
    120-135, x 0.70-0.78 m)."""

    def capture(self, timeout_s: float) -> Any:
        frame = super().capture(timeout_s)
        frame.depth_m[:, 120:136] = 0.76
        return frame


def test_a_wall_of_the_bed_tray_in_a_detectors_box_is_not_the_tools() -> None:
    """A box over a bar that touches the tray's wall: with the bed's extent the tool's
    relief mask stops at the wall (the bar's 0.41 m), without it the wall's points join it
    and the tool reads 8 cm longer; nor is the wall an unrecognised object, though its
    points are still an obstacle of the bar."""
    from cells.perception import CellPerception

    class _Det:
        def detect(self, rgb: np.ndarray) -> list[Any]:
            from perception.infer import Detection2D

            return [Detection2D(3, "screwdriver", 0.9, (38.0, 53.0, 142.0, 67.0))]

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    walls = TrayWalls((0.15, 0.70, -0.28, 0.28), 0.04, 0.08)
    bed = ToolPerceptionConfig(min_score=0.3, min_points=20, tray=walls)
    open_bed = replace(bed, tray=None)
    lengths = {}
    for name, cfg in (("tray", bed), ("open", open_bed)):
        p = CellPerception(_TrayCamera(), T_base_cam, "model", ("screwdriver",), cfg, _Det())
        got = p.perceive("tools", 5.0)
        assert len(got.targets) == 1
        lengths[name] = float(got.targets[0].extent_m[0])
        if name == "tray":
            assert got.unrecognised == ()
            obs = got.targets[0].seen.obstacles_base_m
            assert obs is not None
            assert float(np.max(np.asarray(obs)[:, 0])) > 0.72
    assert lengths["tray"] == pytest.approx(0.40, abs=0.02)
    assert lengths["open"] > lengths["tray"] + 0.05


def test_a_segmenters_mask_of_the_trays_wall_is_no_tool() -> None:
    """A model that never saw the tray takes a stretch of its wall for a wrench (A42: 25
    of 86 grasps planned on a wall, each "slipping" in the hold): a mask that is all wall
    is dropped, a tool's mask that spills onto the wall keeps the tool's own pixels (the
    bar's 0.41 m, not 8 cm more), and without the tray both are taken as they are."""
    from cells.perception import CellPerception
    from perception.infer import Detection2D

    wall = np.zeros((120, 160), dtype=bool)
    wall[35:85, 121:135] = True  # the wall's top, x 0.70-0.78 m
    bar = np.zeros((120, 160), dtype=bool)
    bar[55:65, 40:136] = True  # the bar and the wall beyond its end

    class _Det:
        def __init__(self, masks: list[np.ndarray]) -> None:
            self.masks = masks

        def detect(self, rgb: np.ndarray) -> list[Any]:
            return [Detection2D(4, "wrench", 0.8, (0.0, 0.0, 160.0, 120.0), m) for m in self.masks]

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    walls = TrayWalls((0.15, 0.70, -0.28, 0.28), 0.04, 0.08)
    bed = ToolPerceptionConfig(min_score=0.3, min_points=20, tray=walls)
    p = CellPerception(_TrayCamera(), T_base_cam, "model", ("wrench",), bed, _Det([wall]))
    got = p.perceive("tools", 5.0)
    assert got.targets == ()
    (region,) = got.unrecognised  # the bar no mask names, and not the wall
    assert region.startswith("0.39 x 0.05 m")
    p = CellPerception(_TrayCamera(), T_base_cam, "model", ("wrench",), bed, _Det([bar]))
    (t,) = p.perceive("tools", 5.0).targets
    assert float(t.extent_m[0]) == pytest.approx(0.40, abs=0.02)
    open_bed = replace(bed, tray=None)
    p = CellPerception(_TrayCamera(), T_base_cam, "model", ("wrench",), open_bed, _Det([wall]))
    assert len(p.perceive("tools", 5.0).targets) == 1
    p = CellPerception(_TrayCamera(), T_base_cam, "model", ("wrench",), open_bed, _Det([bar]))
    (t,) = p.perceive("tools", 5.0).targets
    assert float(t.extent_m[0]) > 0.45


def test_a_bed_the_camera_does_not_all_see_is_an_error_at_the_first_look() -> None:
    """A tray that runs past the view's far edge (x 0.93 m at the bed) is refused with the
    points it cannot see and what to do, before any target; the shipped tool cell's tray
    is all in its calibrated camera's view, walls included."""
    from cells.perception import CellPerception
    from controller.wiring import T_base_cam_from, bed_tray
    from perception.heap import bed_out_of_view

    T_base_cam = np.diag([1.0, -1.0, -1.0, 1.0])
    T_base_cam[:3, 3] = (0.5, 0.0, 0.8)
    walls = TrayWalls((0.15, 1.0, -0.28, 0.28), 0.04, 0.02)
    cfg = ToolPerceptionConfig(min_score=0.3, min_points=20, tray=walls)
    p = CellPerception(_BedCamera(), T_base_cam, "model", ("screwdriver",), cfg, _ShyDetector(1))
    for _ in range(2):  # and again at the next look: the bed has not moved into view
        with pytest.raises(PerceptionError, match=r"not all in the camera's view.*\(0\.9"):
            p.perceive("tools", 5.0)
    in_view = replace(cfg, tray=replace(walls, inner_xy_m=(0.15, 0.8, -0.28, 0.28)))
    ok = CellPerception(_BedCamera(), T_base_cam, "model", ("screwdriver",), in_view,
                        _ShyDetector(1))  # fmt: skip
    assert len(ok.perceive("tools", 5.0).targets) == 1

    from controller.wiring import raw_section
    from drivers.base import CameraIntrinsics

    shipped = load_config(Path(__file__).resolve().parents[2] / "config/tool_sorting.toml")
    tray = bed_tray(shipped)
    assert tray is not None
    data, _ = raw_section(shipped, "calibration")
    c = data.get("calibration", data)
    K = CameraIntrinsics(int(c["width_px"]), int(c["height_px"]), float(c["fx_px"]),
                         float(c["fy_px"]), float(c["cx_px"]), float(c["cy_px"]))  # fmt: skip
    assert bed_out_of_view(tray.inner_xy_m, tray.wall_height_m, K, T_base_cam_from(shipped)) == ()
