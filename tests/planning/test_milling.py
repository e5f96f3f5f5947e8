"""Tests for half-lap pocket toolpaths and the milling joint paths of KUKA #2."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.errors import PlanningError
from common.frames import invert_T, make_T
from planning.kinematics import KR270
from planning.log_grasp import LogGraspConfig, LogGraspProblem, MillingStation
from planning.log_model import SPECIES, HalfLapJoint, cylinder_log_model
from planning.milling import (
    MillingConfig,
    MillingReason,
    feed_m_s_for,
    plan_joint_milling,
    plan_log_milling,
    pocket_toolpath,
)

JOINT = HalfLapJoint(0.6, np.pi / 2, 0.045, 0.1, 0.14)


@pytest.fixture(scope="module")
def setup():
    model = cylinder_log_model("cyl", 1.2, 0.05, SPECIES["oak"], (JOINT,))
    T_log_grasp = LogGraspProblem(model, LogGraspConfig(check_reach=False)).grasp_frames(
        np.array([[0.1, 0.9, -np.pi / 2]])
    )[0]
    return model, T_log_grasp


def test_toolpath_clears_the_pocket_within_its_walls():
    """Cutter centres stay a radius inside the walls, run out across, reach the floor exactly."""
    cfg = MillingConfig()
    path, cut = pocket_toolpath(JOINT, cfg)
    r = 0.5 * cfg.cutter_diameter_m
    c = path[cut]
    assert np.all(np.abs(c[:, 0]) <= 0.5 * JOINT.width_m - r + 1e-12)
    assert c[:, 0].min() == pytest.approx(-(0.5 * JOINT.width_m - r))
    assert np.abs(c[:, 1]).max() == pytest.approx(0.5 * JOINT.length_m + r)
    assert c[:, 2].min() == pytest.approx(-JOINT.depth_m)
    assert np.all(c[:, 2] >= -JOINT.depth_m - 1e-12)
    levels = np.unique(np.round(c[:, 2], 9))
    assert np.all(np.diff(np.sort(levels)) <= cfg.step_down_m + 1e-9)
    assert len(levels) == 5


def test_passes_overlap_by_the_stepover():
    """Neighbouring passes are at most stepover × diameter apart, so no ridge is left."""
    cfg = MillingConfig(stepover_ratio=0.5)
    path, cut = pocket_toolpath(JOINT, cfg)
    xs = np.unique(np.round(path[cut][:, 0], 9))
    assert np.diff(xs).max() <= 0.5 * cfg.cutter_diameter_m + 1e-9


def test_approach_and_retract_above_the_surface():
    """The path starts and ends above the highest surface, not cutting."""
    path, cut = pocket_toolpath(JOINT, MillingConfig(safe_height_m=0.03), top_z_m=0.008)
    assert not cut[0]
    assert not cut[-1]
    assert path[0, 2] == pytest.approx(0.038)
    assert path[-1, 2] == pytest.approx(0.038)


def test_invalid_pockets_are_rejected():
    """Deeper than 50 mm or narrower than the cutter breaks the contract."""
    with pytest.raises(PlanningError):
        pocket_toolpath(dataclasses.replace(JOINT, depth_m=0.06), MillingConfig())
    with pytest.raises(PlanningError):
        pocket_toolpath(dataclasses.replace(JOINT, width_m=0.01), MillingConfig())


def test_feed_follows_species_in_paper_range():
    """Feed is the species' 400–500 mm/min in m/s."""
    for name, sp in SPECIES.items():
        m = cylinder_log_model(name, 1.0, 0.05, sp)
        assert feed_m_s_for(m) == pytest.approx(sp.feed_mm_min / 60000.0)
        assert 400 / 60000 <= feed_m_s_for(m) <= 500 / 60000


def test_joint_path_reproduces_the_toolpath(setup):
    """FK of KUKA #2's joint path puts the cutter tip on the log-frame path at the station."""
    model, T_log_grasp = setup
    plan = plan_joint_milling(model, JOINT, T_log_grasp)
    assert plan.ok, plan.reason
    st = MillingStation()
    T_flange = KR270.fk_batch(plan.q_milling_rad)
    tip_world = (st.T_world_milling_base @ T_flange @ st.T_flange_spindle_tcp)[:, :3, 3]
    tip_log = (invert_T(plan.T_world_log)[:3, :3] @ tip_world.T).T + invert_T(plan.T_world_log)[
        :3, 3
    ]
    assert np.abs(tip_log - plan.path_log_m).max() < 1e-6
    assert np.abs(np.diff(plan.q_milling_rad, axis=0)).max() <= MillingConfig().max_joint_step_rad
    assert plan.spindle_rpm == 18000.0
    assert plan.feed_m_s == pytest.approx(400 / 60000)
    assert plan.cut_time_s == pytest.approx(plan.cut_length_m / plan.feed_m_s)


def test_handling_robot_presents_the_grasped_log(setup):
    """KUKA #1's presentation pose holds the grasp frame where the log pose puts it."""
    model, T_log_grasp = setup
    plan = plan_joint_milling(model, JOINT, T_log_grasp)
    g = MillingConfig().gripper
    st = MillingStation()
    T_world_flange = st.T_world_handling_base @ KR270.fk(plan.q_handling_rad)
    T_world_grasp = T_world_flange @ invert_T(g.T_grasp_flange(plan.gripper_theta_rad))
    assert np.allclose(T_world_grasp, plan.T_world_log @ T_log_grasp, atol=1e-6)
    # The pocket sits on the milling point with its normal on the station z.
    T_world_joint = plan.T_world_log @ model.T_log_joint(JOINT)
    assert np.allclose(T_world_joint[:3, 3], st.T_world_station[:3, 3], atol=1e-9)
    assert np.allclose(T_world_joint[:3, 2], st.T_world_station[:3, 2], atol=1e-9)


def test_unreachable_station_is_a_value_not_an_exception(setup):
    """With KUKA #2 out of reach every plan reports ik_unreachable."""
    model, T_log_grasp = setup
    far = MillingStation(T_world_milling_base=make_T(np.eye(3), np.array([9.0, 0.0, 0.0])))
    plans = plan_log_milling(model, T_log_grasp, MillingConfig(station=far))
    assert len(plans) == 1
    assert not plans[0].ok
    assert plans[0].reason == MillingReason.IK_UNREACHABLE
    assert plans[0].q_milling_rad.shape == (0, 6)
