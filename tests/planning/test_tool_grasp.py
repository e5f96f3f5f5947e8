"""Tests of planning.tool_grasp: geometry of the plan, force plan, rejections, golden scene."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planning.collision import AUBO_I5_LINKS, Box, CellCollisionModel, CollisionConfig
from planning.finray import GripForceReason
from planning.kinematics import AUBO_I5
from planning.tool_grasp import (
    TOOL_CLASSES,
    ToolGraspConfig,
    ToolGraspPlan,
    ToolGraspPlanner,
    ToolGraspReason,
    ToolTarget,
    plan_tool_grasp,
)

EXTENT_M = {
    "drill": (0.25, 0.07, 0.20),
    "hammer": (0.33, 0.035, 0.10),
    "pliers": (0.20, 0.05, 0.02),
    "screwdriver": (0.22, 0.03, 0.03),
    "wrench": (0.25, 0.04, 0.015),
}
CFG = ToolGraspConfig()


def _target(
    cls: str = "hammer",
    p: tuple[float, float, float] | None = None,
    yaw: float = 0.4,
    width: float | None = None,
    score: float = 0.9,
) -> ToolTarget:
    ext = EXTENT_M.get(cls, (0.2, 0.04, 0.03))
    if width is not None:
        ext = (ext[0], width, ext[2])
    pos = np.array(p if p is not None else (0.45, 0.10, ext[2] / 2))
    return ToolTarget(cls, score, pos, yaw, ext)


def _tcp(q: np.ndarray) -> np.ndarray:
    return AUBO_I5.fk_batch(np.atleast_2d(q)) @ CFG.T_flange_tcp


def _with_pose(tgt: ToolTarget) -> ToolTarget:
    c, s = math.cos(tgt.yaw_rad), math.sin(tgt.yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = tgt.p_base_m
    return dataclasses.replace(tgt, T_base_obj=T)


def test_bare_yaw_grasps_box_centre() -> None:
    """Without a full pose the heavy end is unknown, so the grasp is at the box centre."""
    tgt = _target("hammer", yaw=0.4)
    plan = plan_tool_grasp(tgt)
    assert plan.ok, plan.reason
    np.testing.assert_allclose(plan.T_base_tcp_grasp[:3, 3], tgt.p_base_m, atol=1e-12)


def test_plan_geometry_hammer() -> None:
    """An ok plan descends vertically onto the COM, lifts 20 cm, carries above the bin, releases."""
    tgt = _with_pose(_target("hammer", yaw=0.4))
    plan = plan_tool_grasp(tgt)
    assert plan.ok, plan.reason
    names = [s.name for s in plan.waypoints]
    assert names == ["pregrasp", "grasp", "lift", "carry", "release"]
    seg = {s.name: s for s in plan.waypoints}
    # Grasp point at the centre of mass: 8 cm along the principal axis for the hammer.
    com = tgt.p_base_m + 0.08 * np.array([math.cos(0.4), math.sin(0.4), 0.0])
    np.testing.assert_allclose(plan.T_base_tcp_grasp[:3, 3], com, atol=1e-12)
    # Approach from above, fingers closing across the principal axis.
    np.testing.assert_allclose(plan.T_base_tcp_grasp[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)
    axis = np.array([math.cos(0.4), math.sin(0.4), 0.0])
    assert abs(float(plan.T_base_tcp_grasp[:3, 0] @ axis)) < 1e-12
    pre = _tcp(seg["pregrasp"].q_rad)[-1]
    np.testing.assert_allclose(pre[:3, 3], com + np.array([0, 0, CFG.approach_height_m]), atol=1e-9)
    down = _tcp(seg["grasp"].q_rad)
    np.testing.assert_allclose(down[-1], plan.T_base_tcp_grasp, atol=1e-9)
    assert np.abs(down[:, :2, 3] - com[:2]).max() < 1e-9
    up = _tcp(seg["lift"].q_rad)
    assert up[-1, 2, 3] - down[-1, 2, 3] == pytest.approx(0.20, abs=1e-9)
    # Over the bin the hammer's middle, 8 cm from the grip, is over the bin's centre.
    bin_p = np.asarray(CFG.bins_base_m["hammer"])
    centre_tcp = plan.T_base_tcp_grasp[:3, :3].T @ (tgt.p_base_m - com)
    carry = _tcp(seg["carry"].q_rad)[-1]
    shift = carry[:3, :3] @ centre_tcp
    np.testing.assert_allclose(
        carry[:3, 3] + shift, bin_p + np.array([0, 0, CFG.carry_height_m]), atol=1e-9
    )
    rel = _tcp(seg["release"].q_rad)[-1]
    np.testing.assert_allclose(
        rel[:3, 3] + shift, bin_p + np.array([0, 0, CFG.release_height_m]), atol=1e-9
    )
    assert [s.gripper for s in plan.waypoints] == ["open", "close", "none", "none", "open"]
    all_q = np.concatenate([s.q_rad for s in plan.waypoints])
    assert AUBO_I5.within_limits(all_q).all()
    # Consecutive Cartesian samples move joints by less than the jump threshold.
    for name in ("grasp", "lift", "release"):
        assert np.abs(np.diff(seg[name].q_rad, axis=0)).max() < CFG.max_joint_step_rad


def test_force_plan_of_drill_follows_model() -> None:
    """The drill's force is 1.3x its slip threshold; actuation and torque follow from it."""
    plan = plan_tool_grasp(_target("drill"))
    assert plan.ok, plan.reason
    threshold = 1.80 * (9.81 + 1.0) / (4 * 0.46)
    assert plan.force_n == pytest.approx(1.3 * threshold)
    assert plan.actuation_mm == pytest.approx((plan.force_n - 0.11) / 2.56)
    assert 0.0 < plan.motor_torque_nm <= CFG.motor_rated_torque_nm
    assert plan.width_grasp_m == pytest.approx(0.07)
    assert plan.width_open_m == pytest.approx(0.09)


def test_full_pose_overrides_yaw() -> None:
    """A target with T_base_obj plans the same grasp as the equivalent position + yaw."""
    yaw = -0.7
    tgt = _target("wrench", yaw=yaw)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    T[:3, 3] = tgt.p_base_m
    with_pose = dataclasses.replace(tgt, yaw_rad=2.0, T_base_obj=T)
    np.testing.assert_allclose(
        plan_tool_grasp(with_pose).T_base_tcp_grasp,
        plan_tool_grasp(tgt).T_base_tcp_grasp,
        atol=1e-12,
    )


@pytest.mark.parametrize(
    ("target", "config", "reason"),
    [
        (_target("drill", width=0.15), CFG, ToolGraspReason.TOO_WIDE),
        (_target("screwdriver", width=0.005), CFG, ToolGraspReason.TOO_NARROW),
        (_target("hammer", p=(1.6, 0.0, 0.05)), CFG, ToolGraspReason.UNREACHABLE),
        (
            _target("drill"),
            dataclasses.replace(CFG, motor_rated_torque_nm=0.02),
            GripForceReason.TORQUE,
        ),
        (_target("drill"), dataclasses.replace(CFG, slip_safety_factor=0.9), GripForceReason.SLIP),
        (_target("spanner"), CFG, ToolGraspReason.UNKNOWN_CLASS),
        (_target("pliers", score=0.1), CFG, ToolGraspReason.LOW_SCORE),
        (
            _target("pliers"),
            dataclasses.replace(CFG, bins_base_m={**CFG.bins_base_m, "pliers": (3.0, 0.0, 0.0)}),
            ToolGraspReason.BIN_UNREACHABLE,
        ),
    ],
    ids=["too_wide", "too_narrow", "unreachable", "torque", "slip", "unknown", "score", "bin"],
)
def test_rejections_carry_reasons(target: ToolTarget, config: ToolGraspConfig, reason: str) -> None:
    """Each failed check gives ok=False, its reason and no waypoints, without raising."""
    plan = ToolGraspPlanner(config).plan(target)
    assert isinstance(plan, ToolGraspPlan)
    assert not plan.ok
    assert plan.reason == reason
    assert plan.waypoints == ()


def test_config_requires_bins_for_classes() -> None:
    """A class without a bin is a configuration error raised at construction."""
    from common.errors import PlanningError

    with pytest.raises(PlanningError):
        ToolGraspConfig(bins_base_m={"drill": (0.3, 0.4, 0.0)})


# Golden scene: seed 7, 8 tools on the ground in front of the AUBO, planned from home.
GOLDEN = [
    ("wrench", 3.992, 1.517, 0.0352, [0.4944, -0.4173, 1.4047, 0.2513, 1.5708, -0.9206]),
    ("screwdriver", 2.67, 1.0, 0.0235, [0.828, -0.0197, 1.8785, 0.3274, 1.5708, 0.7949]),
    ("pliers", 4.538, 1.73, 0.04, [0.1725, -0.2607, 1.6132, 0.3031, 1.5708, 1.4101]),
    ("wrench", 3.992, 1.517, 0.0352, [-0.1231, 0.1009, 2.0146, 0.3429, 1.5708, 0.222]),
    ("pliers", 4.538, 1.73, 0.04, [0.8152, -0.3182, 1.5371, 0.2845, 1.5708, -1.0237]),
    ("pliers", 4.538, 1.73, 0.04, [0.7811, -0.3598, 1.4798, 0.2688, 1.5708, -0.5717]),
    ("wrench", 3.992, 1.517, 0.0352, [-0.3534, -0.3248, 1.5351, 0.289, 1.5708, -0.5776]),
    ("drill", 13.748, 5.327, 0.1211, [0.2063, 0.0284, 1.6947, 0.0955, 1.5708, 0.7267]),
]


def test_golden_seeded_scene() -> None:
    """A fixed-seed scene plans to the recorded classes, forces, torques and pregrasp joints
    (recorded with the pregrasp 10 cm over the grasp)."""
    rng = np.random.default_rng(7)
    planner = ToolGraspPlanner(ToolGraspConfig(approach_height_m=0.10))
    for cls_exp, force, act, torque, q_pre in GOLDEN:
        cls = TOOL_CLASSES[int(rng.integers(5))]
        p = np.array([rng.uniform(0.3, 0.65), rng.uniform(-0.35, 0.35), EXTENT_M[cls][2] / 2])
        plan = planner.plan(
            ToolTarget(cls, 0.9, p, float(rng.uniform(-np.pi, np.pi)), EXTENT_M[cls])
        )
        assert cls == cls_exp
        assert plan.ok, plan.reason
        assert plan.force_n == pytest.approx(force, abs=1e-3)
        assert plan.actuation_mm == pytest.approx(act, abs=1e-3)
        assert plan.motor_torque_nm == pytest.approx(torque, abs=1e-4)
        np.testing.assert_allclose(plan.waypoints[0].q_rad[-1], q_pre, atol=1e-4)


def _cell(extra: tuple[Box, ...] = ()) -> CellCollisionModel:
    ground = Box.axis_aligned("ground", (0.2, 0.0, -0.05), (2.0, 2.0, 0.1))
    bins = tuple(
        Box.axis_aligned(f"bin_{c}", (x, y, z / 2), (0.15, 0.15, z))
        for c, (x, y, z) in CFG.bins_base_m.items()
    )
    ignore = frozenset({("base", "ground")})
    return CellCollisionModel((ground, *bins, *extra), AUBO_I5_LINKS, CollisionConfig(0.02, ignore))


def test_plans_clear_of_ground_and_bins() -> None:
    """With the ground and bins modelled, a flat wrench and the drill still plan cleanly."""
    planner = ToolGraspPlanner(collision=_cell())
    for cls in ("wrench", "drill"):
        plan = planner.plan(_target(cls))
        assert plan.ok, (cls, plan.reason)


def test_obstacle_over_tool_is_collision_risk() -> None:
    """A box hanging where the gripper must descend rejects the grasp as collision_risk."""
    tgt = _target("hammer")
    plan_free = ToolGraspPlanner(collision=_cell()).plan(tgt)
    assert plan_free.ok, plan_free.reason
    above = plan_free.T_base_tcp_grasp[:3, 3] + np.array([0.0, 0.0, 0.12])
    planner = ToolGraspPlanner(collision=_cell((Box.axis_aligned("lamp", above, (0.1, 0.1, 0.1)),)))
    plan = planner.plan(tgt)
    assert not plan.ok
    assert plan.reason == ToolGraspReason.COLLISION


@pytest.mark.parametrize("yaw", [0.0, 0.7, -1.2, 2.5])
def test_release_lays_the_tool_along_its_bins_long_side(yaw: float) -> None:
    """Over the bin the tool's axis (square to the closing TCP x) runs radially, along the
    long side of a bin that faces the robot, however the tool lay on the bed."""
    planner = ToolGraspPlanner()
    tgt = _target("drill", yaw=yaw)
    plan = planner.plan(tgt)
    assert plan.ok, plan.reason
    release = next(s for s in plan.waypoints if s.name == "release")
    T = _tcp(release.q_rad[-1:])[0]
    tool_axis = math.atan2(T[1, 0], T[0, 0]) - math.pi / 2
    bx, by, _ = CFG.bins_base_m["drill"]
    off = (tool_axis - math.atan2(by, bx) + math.pi / 2) % math.pi - math.pi / 2
    assert abs(off) < math.radians(1.0)


@pytest.mark.parametrize(("offset_m", "yaw"), [(0.12, 0.4), (-0.14, -1.0), (0.0, 2.0)])
def test_the_carry_puts_the_tools_centre_over_the_bin_not_the_grasp_point(
    offset_m: float, yaw: float
) -> None:
    """A hammer gripped off its middle (the station its neighbours left free): over the
    bin its centre, where the TCP holds it relative to itself, lies over the bin's centre
    within a millimetre; the TCP is off by the grasp's offset (B20: four hammers gripped
    9-14 cm off their middle ended on the floor beside their bin)."""
    tgt = _with_pose(_target("hammer", yaw=yaw))
    axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    tgt = dataclasses.replace(tgt, p_grasp_base_m=tgt.p_base_m + offset_m * axis)
    plan = ToolGraspPlanner().plan(tgt)
    assert plan.ok, plan.reason
    T_grasp = np.asarray(plan.T_base_tcp_grasp)
    centre_tcp = T_grasp[:3, :3].T @ (np.asarray(tgt.p_base_m) - T_grasp[:3, 3])
    T = _tcp(plan.waypoints[-1].q_rad[-1:])[0]  # where the jaws open
    centre = T[:3, :3] @ centre_tcp + T[:3, 3]
    bx, by, _ = CFG.bins_base_m["hammer"]
    assert np.hypot(centre[0] - bx, centre[1] - by) < 1e-3
    assert np.hypot(T[0, 3] - bx, T[1, 3] - by) == pytest.approx(abs(offset_m), abs=2e-3)


def test_the_free_move_to_the_pregrasp_passes_over_the_transit_height() -> None:
    """The pregrasp segment first reaches a pose at ``transit_height_m`` over the pregrasp,
    then drops to it: the open fingers never sweep low across the bed's other tools."""
    plan = ToolGraspPlanner().plan(_target("drill"))
    assert plan.ok, plan.reason
    pre = plan.waypoints[0]
    assert pre.name == "pregrasp"
    assert len(pre.q_rad) == 2
    above, at = _tcp(pre.q_rad)
    assert above[2, 3] == pytest.approx(CFG.transit_height_m, abs=1e-6)
    np.testing.assert_allclose(above[:2, 3], at[:2, 3], atol=1e-6)
    assert at[2, 3] == pytest.approx(plan.T_base_tcp_grasp[2, 3] + CFG.approach_height_m, abs=1e-6)
    high = dataclasses.replace(CFG, transit_height_m=0.0)  # no higher than the pregrasp: none
    assert len(ToolGraspPlanner(high).plan(_target("drill")).waypoints[0].q_rad) == 1


def _free_moves_s(plan: ToolGraspPlan, q_start: np.ndarray) -> float:
    """The approach from ``q_start`` and the carry from the lift, timed as the driver
    times them at the arm's full limits."""
    from planning.trajectory import time_move

    seg = {s.name: np.asarray(s.q_rad).reshape(-1, 6) for s in plan.waypoints}
    lim = CFG.motion_limits
    approach = time_move(np.vstack([q_start, seg["pregrasp"]]), lim, 0.01, free=True)[0]
    carry = time_move(np.vstack([seg["lift"][-1:], seg["carry"]]), lim, 0.01, free=True)[0]
    return approach + carry


def test_a_plan_from_where_the_arm_is_takes_the_quicker_way_round() -> None:
    """The jaws close alike either way round, and a bin takes a tool either way along
    it: planned from where the arm stands (the last bin), each pick's approach and carry
    take no longer than the plan that only stays near the reference posture, and 20
    seeded picks in a row take less time in those moves (67.1 s against 68.8 s)."""
    rng = np.random.default_rng(11)
    planner = ToolGraspPlanner()
    q_ref = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
    q_now = np.array([-1.57, 0.3, 1.9, 0.0, 1.57, 0.0])
    quick_total = near_total = 0.0
    for _ in range(20):
        cls = TOOL_CLASSES[int(rng.integers(5))]
        p = np.array([rng.uniform(0.3, 0.65), rng.uniform(-0.35, 0.35), EXTENT_M[cls][2] / 2])
        tgt = ToolTarget(cls, 0.9, p, float(rng.uniform(-np.pi, np.pi)), EXTENT_M[cls])
        quick, near = planner.plan(tgt, q_ref, q_now), planner.plan(tgt, q_ref)
        assert quick.ok, quick.reason
        assert near.ok, near.reason
        t_quick, t_near = _free_moves_s(quick, q_now), _free_moves_s(near, q_now)
        assert t_quick <= t_near + 1e-6
        quick_total, near_total = quick_total + t_quick, near_total + t_near
        q_now = np.asarray(quick.waypoints[-1].q_rad)[-1]
    assert quick_total < 0.99 * near_total, (quick_total, near_total)


@pytest.mark.parametrize("yaw", [0.0, 1.1, -2.4])
def test_the_carry_is_the_quickest_of_both_turns_and_the_nearest_postures(yaw: float) -> None:
    """Over the bin the tool lies along it either way round, in any of the arm's nearest
    postures there: the carry is the one of those the driver moves quickest from the
    lift (the TCP's least turn alone had the wrist turn up to 4.5 rad)."""
    from planning.kinematics import invert_se3
    from planning.tool_grasp import CARRY_BRANCHES, top_down_tcp
    from planning.trajectory import time_move

    planner = ToolGraspPlanner()
    plan = planner.plan(_target("hammer", yaw=yaw))
    assert plan.ok, plan.reason
    seg = {s.name: np.asarray(s.q_rad).reshape(-1, 6) for s in plan.waypoints}
    q_lift = seg["lift"][-1]
    lim = CFG.motion_limits

    def move_s(q: np.ndarray) -> float:
        return time_move(np.vstack([q_lift, q]), lim, 0.01)[0]

    b = np.asarray(CFG.bins_base_m["hammer"])
    along = math.atan2(b[1], b[0]) + math.pi / 2
    times = []
    for turn in (0.0, math.pi):
        T = top_down_tcp(b + np.array([0.0, 0.0, CFG.carry_height_m]), along + turn)
        ik = planner.robot.ik(T @ invert_se3(CFG.T_flange_tcp), q_lift)
        times += [move_s(q) for q in ik.solutions_rad[:CARRY_BRANCHES]]
    assert move_s(seg["carry"][-1]) == pytest.approx(min(times), abs=1e-6)


def test_a_low_approach_is_taken_only_where_its_check_clears_it() -> None:
    """Given a check of the way and ``low_transit_heights_m``, the pregrasp move takes the
    first height whose way the check passes (0.0: no via point), shorter than the move
    through the transit pose; the check sees the joints from where the arm is to the
    pregrasp; refused every time, the plan goes through the transit pose as without it."""
    cfg = dataclasses.replace(CFG, low_transit_heights_m=(0.0, 0.16))
    planner = ToolGraspPlanner(cfg)
    q_ref = np.array([0.0, -0.26, 1.74, 0.43, 1.57, 0.0])
    q_now = np.array([1.57, 0.3, 1.9, 0.0, 1.57, 0.0])  # over a side bin
    tgt = _target("hammer", p=(0.5, -0.1, 0.05))
    seen: list[np.ndarray] = []

    def accept(q_way: np.ndarray) -> bool:
        seen.append(np.asarray(q_way))
        return True

    low = planner.plan(tgt, q_ref, q_now, accept)
    assert low.ok, low.reason
    assert len(low.waypoints[0].q_rad) == 1  # straight on to the pregrasp
    np.testing.assert_allclose(seen[0][0], q_now, atol=1e-9)
    np.testing.assert_allclose(seen[0][-1], low.waypoints[0].q_rad[-1], atol=1e-9)
    tcp_steps = np.linalg.norm(np.diff(_tcp(seen[0])[:, :3, 3], axis=0), axis=1)
    assert tcp_steps.max() <= 0.008  # closer than a finger's thickness (12 mm)

    def via_only(q_way: np.ndarray) -> bool:
        """Only a way through the pose 0.16 m over the pregrasp."""
        p = _tcp(q_way)[:, :3, 3]
        over = np.linalg.norm(p[:, :2] - p[-1, :2], axis=1) < 2e-3
        return bool(np.any(over & (np.abs(p[:, 2] - 0.16) < 2e-3)))

    mid = planner.plan(tgt, q_ref, q_now, via_only)
    assert mid.ok, mid.reason
    above, _ = _tcp(mid.waypoints[0].q_rad)
    assert above[2, 3] == pytest.approx(0.16, abs=1e-6)
    high = planner.plan(tgt, q_ref, q_now, lambda q: False)
    plain = ToolGraspPlanner().plan(tgt, q_ref, q_now)
    np.testing.assert_allclose(high.waypoints[0].q_rad, plain.waypoints[0].q_rad)
    assert _tcp(high.waypoints[0].q_rad)[0][2, 3] == pytest.approx(CFG.transit_height_m, abs=1e-6)
    assert _free_moves_s(low, q_now) < _free_moves_s(mid, q_now) < _free_moves_s(high, q_now)


def test_a_long_tool_gripped_off_its_middle_is_carried_clear_of_the_arm() -> None:
    """A drill 0.38 m long gripped 11 cm off its middle near the bed's near edge: the
    quickest carry to the drill bin swings its far end through the forearm (the arm folds
    over the bins at 0.65 m). With the held-tool check the plan takes another turn or
    posture over the bin that keeps 2 cm; without it, the tool and the forearm overlap.
    Where no carry keeps it, the one that comes least near is taken."""
    from planning.collision import check_held
    from planning.trajectory import path_geometry

    bins = {
        name: (0.65 * math.cos(a), 0.65 * math.sin(a), 0.12)
        for name, a in zip(
            TOOL_CLASSES, (math.pi / 2, 2.0944, 2.618, -math.pi / 2, -2.0944), strict=True
        )
    }
    yaw, length, height = 0.08, 0.38, 0.09
    T = np.eye(4)
    T[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0],
                 [0.0, 0.0, 1.0]]  # fmt: skip
    T[:3, 3] = (0.228, 0.191, 0.02)
    target = ToolTarget("drill", 0.9, T[:3, 3].copy(), yaw, (length, 0.035, height), T,
                        T[:3, 3] + 0.112 * T[:3, 0])  # fmt: skip
    home = (0.0, -0.26, 1.75, 0.44, 1.57, 0.0)
    gaps = {}
    for name, links in (("checked", AUBO_I5_LINKS), ("unchecked", None)):
        planner = ToolGraspPlanner(ToolGraspConfig(bins_base_m=bins, held_links=links))
        plan = planner.plan(target, home)
        assert plan.ok, plan.reason
        seg = {s.name: s for s in plan.waypoints}
        Tg = plan.T_base_tcp_grasp
        centre = Tg[:3, :3].T @ (T[:3, 3] - Tg[:3, 3])
        half = 0.5 * length * (Tg[:3, :3].T @ T[:3, 0])
        way = path_geometry(np.vstack([seg["lift"].q_rad[-1], seg["carry"].q_rad]), step_rad=0.05,
                            free=True, limits=planner._seg_limits(seg["carry"]))  # fmt: skip
        report = check_held(planner.robot, way, AUBO_I5_LINKS, planner.config.T_flange_tcp,
                            (centre - half, centre + half), planner.config.held_radius_m,
                            0.0)  # fmt: skip
        gaps[name] = report.min_distance_m
    assert gaps["unchecked"] < 0.0
    assert gaps["checked"] >= 0.02
    # A preference, never a reason to give a tool up: with bins on a 0.5 m arc, where the
    # folded forearm is in every carry's way, and a heap's box (0.25 m high), it plans.
    fat = dataclasses.replace(target, extent_m=(length, 0.035, 0.25))
    assert ToolGraspPlanner().plan(fat, home).ok
