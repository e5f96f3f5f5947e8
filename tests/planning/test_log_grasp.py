"""Tests for the prior log grasp optimisation (paper 000 objectives and screening)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.errors import PlanningError
from common.frames import make_T
from drivers.sim.logs import LogGeneratorConfig, generate_log
from planning.log_grasp import (
    CONSTRAINT_NAMES,
    LogGraspCandidate,
    LogGraspConfig,
    LogGraspProblem,
    MillingStation,
    candidates_from_json,
    candidates_to_json,
    plan_log_grasps,
)
from planning.log_model import SPECIES, HalfLapJoint, Knot, build_log_model, cylinder_log_model
from planning.moead import MOEADConfig

SMALL = MOEADConfig(n_partitions=2, n_gen=8, n_neighbors=6, seed=11)
C = {name: i for i, name in enumerate(CONSTRAINT_NAMES)}


POCKET_UP = HalfLapJoint(0.6, np.pi / 2, 0.04, 0.1, 0.14)  # opens toward +z


def _cyl(joints=(POCKET_UP,), knots=()):
    return cylinder_log_model("cyl", 1.2, 0.05, SPECIES["pine"], joints, knots)


@pytest.fixture(scope="module")
def scanned_model():
    # Pockets anywhere around the log, as when the golden values were recorded.
    g = generate_log(0, config=LogGeneratorConfig(joint_top_clearance_rad=0.0))
    return build_log_model(g.log_id, g.scanned_mesh.vertices, g.species, g.design_joints)


def test_golden_small_run(scanned_model):
    """A fixed-seed small run on generated log 0 reproduces the recorded best candidate."""
    cfg = LogGraspConfig(moead=SMALL, n_candidates=5)
    cands = plan_log_grasps(scanned_model, cfg)
    again = plan_log_grasps(scanned_model, cfg)
    assert [c.to_dict() for c in cands] == [c.to_dict() for c in again]
    best = cands[0]
    assert best.feasible
    assert (best.d_m, best.L_m, best.theta_rad) == pytest.approx(GOLDEN_BEST, abs=1e-6)
    assert best.objectives[0] == pytest.approx(GOLDEN_F1, abs=1e-6)
    assert [c.score for c in cands] == sorted(c.score for c in cands)


# Recorded from this configuration; a change means the optimiser or the model changed.
GOLDEN_BEST = (0.5112566558902069, 0.7515244552155451, -0.3027099118479848)
GOLDEN_F1 = 4.027160868290565


def test_f1_is_inverse_mean_rail_distance():
    """On a straight cylinder f1 is 1 / (rail height − radius) for any θ."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    F, _ = p.evaluate(np.array([[0.1, 0.3, 0.0], [0.2, 0.6, 1.0]]))
    expected = 1.0 / (p.cfg.gripper.rail_above_axis_m - 0.05)
    assert F[:, 0] == pytest.approx(expected, rel=0.01)


def test_stub_under_the_rail_raises_f1_and_violates_clearance():
    """A long branch stub pointing at the rail shortens the rail distance and breaks clearance."""
    stub = Knot(np.array([0.5, 0.0, 0.05]), np.array([0.0, 0.0, 1.0]), 0.015, 0.22, True)
    p = LogGraspProblem(_cyl(knots=(stub,)), LogGraspConfig(check_reach=False))
    F, G = p.evaluate(np.array([[0.2, 0.6, np.pi / 2], [0.2, 0.6, -np.pi / 2]]))
    assert F[0, 0] > F[1, 0]
    assert G[0, C["surface_clearance"]] > 0
    assert G[1, C["surface_clearance"]] <= 0


def test_jaw_on_a_knot_is_screened_out():
    """A jaw pad placed over a knot violates the jaw–knot clearance."""
    knot = Knot(np.array([0.3, 0.05, 0.0]), np.array([0.0, 1.0, 0.0]), 0.015, 0.006, False)
    p = LogGraspProblem(_cyl(joints=(), knots=(knot,)), LogGraspConfig(check_reach=False))
    _, G = p.evaluate(np.array([[0.3, 0.5, 0.0], [0.1, 0.5, 0.0]]))
    assert G[0, C["jaw_knot_clearance"]] > 0
    assert G[1, C["jaw_knot_clearance"]] <= 0


def test_jaw_over_a_joint_is_invalid_and_lowers_processability():
    """A jaw over the pocket violates tool clearance and scores a worse f2."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    F, G = p.evaluate(np.array([[0.6, 0.4, -np.pi / 2], [0.1, 0.9, -np.pi / 2]]))
    assert G[0, C["jaw_joint_clearance"]] > 0
    assert G[1, C["jaw_joint_clearance"]] <= 0
    assert F[0, 1] > F[1, 1]


def test_rail_in_the_spindle_path_is_screened_out():
    """The rail on the pocket's side (joint opens at +z) blocks the spindle; opposite is clear."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    F, G = p.evaluate(np.array([[0.1, 0.9, np.pi / 2], [0.1, 0.9, -np.pi / 2]]))
    assert G[0, C["tool_rail_clearance"]] > 0
    assert G[1, C["tool_rail_clearance"]] <= 0
    assert F[0, 1] > F[1, 1]


def test_jaws_must_stay_on_the_log():
    """A grasp running past the log end is infeasible."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    _, G = p.evaluate(np.array([[0.5, 0.7, 0.0], [0.1, 0.7, 0.0]]))
    assert G[0, C["jaws_inside_log"]] > 0
    assert G[1, C["jaws_inside_log"]] <= 0


def test_f3_is_one_on_a_straight_log_and_grows_with_bend(scanned_model):
    """f3 = 1/|cos α| is 1 on a straight log and above 1 on a bowed one."""
    F, _ = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False)).evaluate(
        np.array([[0.1, 0.9, 0.0]])
    )
    assert F[0, 2] == pytest.approx(1.0, abs=1e-9)
    F, _ = LogGraspProblem(scanned_model, LogGraspConfig(check_reach=False)).evaluate(
        np.array([[0.05, 0.9, 0.0]])
    )
    assert F[0, 2] > 1.0


def test_f4_grows_when_the_joint_overhangs():
    """Cutting a joint far outside the jaws displaces the log more than between them."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    F, _ = p.evaluate(np.array([[0.3, 0.6, -np.pi / 2], [0.85, 0.3, -np.pi / 2]]))
    assert F[1, 3] > 3 * F[0, 3] > 0


def test_f5_prefers_loads_shared_by_both_jaws():
    """A joint between the jaws shares the load (negative f5); an overhang does not."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    F, _ = p.evaluate(np.array([[0.3, 0.6, -np.pi / 2], [0.85, 0.3, -np.pi / 2]]))
    assert F[0, 4] < F[1, 4]
    assert F[0, 4] < 0


def test_f6_lower_when_grasped_near_joint_and_centre_of_mass():
    """Torque about the grasp centre is lower for a centred grasp than a grasp at one end."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    F, _ = p.evaluate(np.array([[0.3, 0.6, -np.pi / 2], [0.85, 0.3, -np.pi / 2]]))
    assert F[0, 5] < F[1, 5]


def test_grasp_frame_matches_the_dual_gripper_frame():
    """T_log_grasp has its origin between the jaws, x along the log, z toward the rail at θ."""
    p = LogGraspProblem(_cyl(), LogGraspConfig(check_reach=False))
    T = p.grasp_frames(np.array([[0.2, 0.6, np.pi / 2]]))[0]
    assert np.allclose(T[:3, 3], [0.5, 0.0, 0.0], atol=1e-9)
    assert np.allclose(T[:3, 0], [1.0, 0.0, 0.0], atol=1e-9)
    assert np.allclose(T[:3, 2], [0.0, 0.0, 1.0], atol=1e-9)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_gripper_geometry_matches_the_simulated_gripper():
    """The planner's gripper numbers equal the simulated gripper's URDF constants."""
    from drivers.sim import urdf

    g = LogGraspConfig().gripper
    assert g.axis_depth_m == urdf.DUAL_AXIS_DEPTH_M
    assert g.rail_above_axis_m == urdf.DUAL_RAIL_ABOVE_AXIS_M
    assert g.jaw_distance_min_m == pytest.approx(2 * urdf.DUAL_SLIDE_MIN_M)
    assert g.jaw_distance_max_m == pytest.approx(2 * urdf.DUAL_SLIDE_MAX_M)
    assert g.theta_joint_limit_rad == pytest.approx(urdf.DUAL_THETA_LIMIT_RAD)


def test_unreachable_station_gives_only_infeasible_candidates():
    """With KUKA #2 standing 10 m away no grasp passes the reach screen."""
    far = MillingStation(T_world_milling_base=make_T(np.eye(3), np.array([10.0, 0.0, 0.0])))
    cfg = LogGraspConfig(moead=SMALL, station=far, n_candidates=3)
    p = LogGraspProblem(_cyl(), cfg)
    assert p.spindle_ok is not None
    assert not p.spindle_ok.any()
    cands = plan_log_grasps(_cyl(), cfg)
    assert cands
    assert not any(c.feasible for c in cands)
    assert all(c.violation > 0 for c in cands)


def test_weights_pick_the_ranking(scanned_model):
    """Putting all weight on f3 ranks the best-aligned Pareto member first."""
    base = LogGraspConfig(moead=SMALL, n_candidates=50)
    only_f3 = dataclasses.replace(base, weights=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    cands = plan_log_grasps(scanned_model, only_f3)
    f3 = [c.objectives[2] for c in cands if c.feasible]
    assert cands[0].objectives[2] == pytest.approx(min(f3))
    with pytest.raises(PlanningError):
        plan_log_grasps(scanned_model, dataclasses.replace(base, weights=(1.0, -1.0, 0, 0, 0, 0)))


def test_progress_callback_and_json_round_trip(scanned_model):
    """The progress hook sees every generation; candidates survive JSON."""
    seen: list[int] = []
    cands = plan_log_grasps(
        scanned_model, LogGraspConfig(moead=SMALL), progress=lambda g, n: seen.append(g)
    )
    assert seen == list(range(1, SMALL.n_gen + 1))
    back = candidates_from_json(candidates_to_json(cands))
    assert [c.to_dict() for c in back] == [c.to_dict() for c in cands]
    assert isinstance(back[0], LogGraspCandidate)
    assert not back[0].T_log_grasp.flags.writeable
    with pytest.raises(PlanningError):
        candidates_from_json('[{"d_m": 1}]')
