"""Tests for the online selection of stored log grasp candidates."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from common.errors import PlanningError
from common.frames import make_T, rot_x
from planning.kinematics import KR270
from planning.log_grasp import LogGraspConfig, LogGraspProblem, plan_log_grasps
from planning.log_model import SPECIES, HalfLapJoint, Knot, cylinder_log_model
from planning.log_select import (
    REJECT_APPROACH,
    REJECT_IK,
    REJECT_JAWS_FLOOR,
    REJECT_JAWS_LOG,
    REJECT_JAWS_NEIGHBOUR,
    REJECT_OFFLINE,
    GraspScene,
    LogSelectConfig,
    LogSelectReason,
    gripper_boxes,
    select_log_grasp,
    upright_variants,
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
    assert sel.reason == LogSelectReason.IK_UNREACHABLE
    assert sel.candidate is None
    assert {r for _, r in sel.rejections} <= {REJECT_IK, REJECT_OFFLINE}
    assert sel.q_grasp_rad.shape == (0,)
    assert select_log_grasp([], T, model).reason == LogSelectReason.IK_UNREACHABLE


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


FLOOR = GraspScene(floor_z_m=0.0)  # the infeed top the log of ``_on_infeed`` lies on
RAISED = LogSelectConfig(grasp_raise_m=0.03, grasp_raise_max_m=0.045)  # as the log cell


def _lowest_pad_z(sel, cfg: LogSelectConfig) -> float:
    centres, halves = gripper_boxes(cfg.gripper, sel.candidate.L_m, cfg.open_width_m)
    R, t = sel.T_base_grasp[:3, :3], sel.T_base_grasp[:3, 3]
    return float((centres[:4] @ R[2] + t[2] - np.abs(R[2]) @ halves[:4].T).min())


def test_a_tilted_rail_drives_the_lower_jaw_into_the_floor(model, candidates):
    """Rolled 30° off upright the best candidate's lower pad would reach under the infeed
    top: it is rejected; upright the same candidate comes down clear of it."""
    theta = candidates[0].theta_rad
    tilted = select_log_grasp(candidates, _on_infeed(np.pi / 2 - theta + np.radians(30)),
                              model, RAISED, scene=FLOOR)  # fmt: skip
    assert (0, REJECT_JAWS_FLOOR) in tilted.rejections
    upright = select_log_grasp(candidates, _rail_up(candidates), model, RAISED, scene=FLOOR)
    assert upright.ok
    assert upright.index == 0
    assert _lowest_pad_z(upright, RAISED) >= RAISED.jaw_clearance_m - 1e-9


def test_a_neighbour_beside_the_jaws_blocks_the_grasp(model, candidates):
    """Points of another log where an opened pad comes down reject the grasp; the same
    log 0.5 m away does not."""
    T = _rail_up(candidates)
    sel = select_log_grasp(candidates, T, model, RAISED, scene=FLOOR)
    T_g = sel.T_base_grasp
    jaw = T_g[:3, 3] - 0.5 * sel.candidate.L_m * T_g[:3, 0]  # the first jaw's centre
    side = T_g[:3, 1]
    for offset_m, blocked in ((0.12, True), (0.5, False)):
        wall = np.array([jaw + offset_m * side + np.array([0.0, 0.0, z])
                         for z in np.linspace(0.0, 0.15, 16)])  # fmt: skip
        again = select_log_grasp(candidates, T, model, RAISED, scene=GraspScene(0.0, wall))
        assert ((sel.index, REJECT_JAWS_NEIGHBOUR) in again.rejections) is blocked
        assert again.ok


def test_a_branch_stub_under_a_pad_blocks_the_grasp(candidates):
    """A stub sticking out of the log's flank where a pad comes down rejects the grasp."""
    plain = cylinder_log_model("cyl", 1.2, 0.05, SPECIES["spruce"], (JOINT,))
    T = _rail_up(candidates)
    sel = select_log_grasp(candidates, T, plain, RAISED, scene=FLOOR)
    T_log_g = sel.candidate.T_log_grasp
    jaw = T_log_g[:3, 3] - 0.5 * sel.candidate.L_m * T_log_g[:3, 0]
    out = T_log_g[:3, 1]  # toward a pad, in the log frame
    stub = Knot(jaw + 0.05 * out, out, 0.012, 0.08, True)
    stubby = cylinder_log_model("cyl", 1.2, 0.05, SPECIES["spruce"], (JOINT,), (stub,))
    again = select_log_grasp(candidates, T, stubby, RAISED, scene=FLOOR)
    assert (sel.index, REJECT_JAWS_LOG) in again.rejections


def test_over_a_thin_log_the_grasp_rises_until_the_pads_clear_the_floor(candidates):
    """A 7 cm log lies lower: the grasp goes up from 3 cm (the pads would stop 5 mm over
    the infeed) by as much as the clearance needs, within the allowed 4.5 cm."""
    thin = cylinder_log_model("thin", 1.2, 0.035, SPECIES["spruce"], (JOINT,))
    T = _rail_up(candidates)
    T[2, 3] = 0.035
    cfg = RAISED
    sel = select_log_grasp(candidates, T, thin, cfg, scene=FLOOR)
    assert sel.ok
    dz = (np.linalg.inv(sel.candidate.T_log_grasp) @ candidates[sel.index].T_log_grasp)[2, 3]
    assert -dz == pytest.approx(0.035, abs=1e-6)  # 0.035 axis + 0.035 − 0.06 = 0.01 m
    assert _lowest_pad_z(sel, cfg) == pytest.approx(cfg.jaw_clearance_m, abs=1e-6)
    capped = select_log_grasp(candidates, T, thin, replace(cfg, grasp_raise_max_m=0.03),
                              scene=FLOOR)  # fmt: skip
    assert (sel.index, REJECT_JAWS_FLOOR) in capped.rejections


def test_upright_variants_stand_the_rail_straight_up(model, candidates):
    """Each variant keeps its candidate's (d, L), turns θ so the rail points up for the
    log as it lies, and carries the offline constraints evaluated at that θ."""
    T = _on_infeed(0.7)
    variants = upright_variants(candidates, T, model, LogGraspConfig())
    assert len(variants) == len(candidates)
    problem = LogGraspProblem(model, LogGraspConfig())
    for c, v in zip(candidates, variants, strict=True):
        assert (v.d_m, v.L_m) == (c.d_m, c.L_m)
        assert (T @ v.T_log_grasp)[2, 2] > np.cos(np.radians(0.5))
        x = np.array([[v.d_m, v.L_m, v.theta_rad]])
        _, G = problem.evaluate(x)
        assert v.feasible == bool(np.all(G <= 0))
        assert np.allclose(v.T_log_grasp, problem.grasp_frames(x)[0])
