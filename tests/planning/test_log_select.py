"""Tests for the online selection of stored log grasp candidates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.errors import PlanningError
from common.frames import make_T, rot_x
from planning.kinematics import KR270
from planning.log_grasp import LogGraspConfig, plan_log_grasps
from planning.log_model import SPECIES, HalfLapJoint, cylinder_log_model
from planning.log_select import (
    REASON_IK_UNREACHABLE,
    REJECT_APPROACH,
    REJECT_IK,
    REJECT_OFFLINE,
    LogSelectConfig,
    select_log_grasp,
)
from planning.moead import MOEADConfig

JOINT = HalfLapJoint(0.6, np.pi / 2, 0.04, 0.1, 0.14)


@pytest.fixture(scope="module")
def model():
    return cylinder_log_model("cyl", 1.2, 0.05, SPECIES["spruce"], (JOINT,))


@pytest.fixture(scope="module")
def candidates(model):
    cfg = LogGraspConfig(moead=MOEADConfig(n_partitions=2, n_gen=10, seed=5), n_candidates=20)
    cands = plan_log_grasps(model, cfg)
    assert any(c.feasible for c in cands)
    return cands


def _on_infeed(roll_rad: float) -> np.ndarray:
    """The log lying on the infeed table in front of KUKA #1, axis along the cell y,
    rolled about its axis (a rail at θ points up for roll = π/2 − θ)."""
    R = np.column_stack([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ rot_x(roll_rad)
    return make_T(R, np.array([1.8, -0.6, 0.05]))


def _rail_up(candidates) -> np.ndarray:
    return _on_infeed(np.pi / 2 - candidates[0].theta_rad)


def test_selected_grasp_is_reachable_and_in_the_scene(model, candidates):
    """The choice is the best passing candidate; FK of its joints gives the grasp flange."""
    T_base_log = _rail_up(candidates)
    sel = select_log_grasp(candidates, T_base_log, model)
    assert sel.ok
    assert sel.reason == ""
    assert sel.candidate is candidates[sel.index]
    assert all(i < sel.index for i, _ in sel.rejections)
    assert np.allclose(sel.T_base_grasp, T_base_log @ sel.candidate.T_log_grasp)
    assert np.allclose(KR270.fk(sel.q_grasp_rad), sel.T_base_flange, atol=1e-6)
    assert sel.T_base_grasp[2, 2] > np.cos(np.radians(75))


def test_pregrasp_backs_off_along_the_grasp_z(model, candidates):
    """The pre-grasp flange is the grasp flange moved 15 cm along the grasp z, same branch."""
    sel = select_log_grasp(candidates, _rail_up(candidates), model)
    pre = KR270.fk(sel.q_pregrasp_rad)
    d = pre[:3, 3] - sel.T_base_flange[:3, 3]
    assert np.linalg.norm(d) == pytest.approx(0.15, abs=1e-6)
    assert np.allclose(d / 0.15, sel.T_base_grasp[:3, 2], atol=1e-6)
    assert np.abs(sel.q_pregrasp_rad - sel.q_grasp_rad).max() < 1.0


def test_rail_under_the_log_is_rejected(model, candidates):
    """Rolling the log half a turn puts the best grasp's rail underneath: it is skipped."""
    best = select_log_grasp(candidates, _rail_up(candidates), model)
    assert best.index == 0
    theta = best.candidate.theta_rad
    # Roll so the chosen rail direction points straight down.
    flipped = select_log_grasp(candidates, _on_infeed(-theta - np.pi / 2), model)
    assert (best.index, REJECT_APPROACH) in flipped.rejections
    assert flipped.index != best.index


def test_unreachable_log_gives_ik_unreachable(model, candidates):
    """A log 10 m away yields no grasp and the ik_unreachable reason."""
    T = make_T(np.eye(3), np.array([10.0, 0.0, 0.05]))
    sel = select_log_grasp(candidates, T, model, LogSelectConfig(max_rail_tilt_rad=np.pi))
    assert not sel.ok
    assert sel.reason == REASON_IK_UNREACHABLE
    assert sel.candidate is None
    assert {r for _, r in sel.rejections} <= {REJECT_IK, REJECT_OFFLINE}
    assert sel.q_grasp_rad.shape == (0,)
    assert select_log_grasp([], T, model).reason == REASON_IK_UNREACHABLE


def test_offline_infeasible_candidates_are_skipped(model, candidates):
    """A candidate marked infeasible offline is never chosen."""
    first = dataclasses.replace(candidates[0], feasible=False)
    sel = select_log_grasp([first, *candidates[1:]], _rail_up(candidates), model)
    assert (0, REJECT_OFFLINE) in sel.rejections
    assert sel.index != 0


def test_milling_reach_is_rechecked(model, candidates):
    """With KUKA #2 moved out of reach every candidate fails the milling check."""
    from planning.log_grasp import MillingStation

    far = MillingStation(T_world_milling_base=make_T(np.eye(3), np.array([0.0, -9.0, 0.0])))
    sel = select_log_grasp(candidates, _rail_up(candidates), model, LogSelectConfig(station=far))
    assert not sel.ok
    assert (0, "milling_unreachable") in sel.rejections


def test_bad_pose_shape_raises(model, candidates):
    """A pose that is not 4x4 breaks the contract."""
    with pytest.raises(PlanningError):
        select_log_grasp(candidates, np.eye(3), model)
