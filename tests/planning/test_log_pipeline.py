"""End-to-end log planning: scan → model → prior grasps → stored → selected → milled."""

from __future__ import annotations

import numpy as np

from common.frames import make_T, rot_x
from drivers.sim.logs import generate_log
from planning.kinematics import KR270
from planning.log_grasp import (
    LogGraspConfig,
    candidates_from_json,
    candidates_to_json,
    plan_log_grasps,
)
from planning.log_model import LogModel, log_model_from_mesh
from planning.log_select import select_log_grasp
from planning.milling import plan_log_milling
from planning.moead import MOEADConfig


def test_generated_log_is_planned_selected_and_milled():
    """A generated log gets a stored grasp that is selected on the infeed and mills every joint."""
    g = generate_log(2)
    model = log_model_from_mesh(g.log_id, g.scanned_mesh, g.species, g.design_joints)
    stored_model = LogModel.from_json(model.to_json())
    cfg = LogGraspConfig(moead=MOEADConfig(n_partitions=2, n_gen=10, seed=4), n_candidates=10)
    stored = candidates_to_json(plan_log_grasps(stored_model, cfg))
    cands = candidates_from_json(stored)
    assert cands[0].feasible
    # The log lies on the infeed rolled so that the best rail points up.
    R_lie = np.column_stack([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T_base_log = make_T(R_lie @ rot_x(np.pi / 2 - cands[0].theta_rad), np.array([1.8, -0.5, 0.06]))
    sel = select_log_grasp(cands, T_base_log, stored_model)
    assert sel.ok, sel.rejections
    assert np.allclose(KR270.fk(sel.q_grasp_rad), sel.T_base_flange, atol=1e-6)
    plans = plan_log_milling(stored_model, sel.candidate.T_log_grasp)
    assert len(plans) == len(g.design_joints)
    for plan, joint in zip(plans, g.design_joints, strict=True):
        assert plan.ok, plan.reason
        assert plan.joint == joint
        assert plan.q_milling_rad.shape == (len(plan.path_log_m), 6)
        assert 400 / 60000 <= plan.feed_m_s <= 500 / 60000
        # The pocket floor lies depth below the mean surface, inside the log.
        floor = plan.path_log_m[plan.is_cut]
        c = stored_model.point_at(joint.s_m)
        T = stored_model.T_log_joint(joint)
        h = (floor - c) @ T[:3, 2]
        assert abs(h.min() - (stored_model.radius_at(joint.s_m) - joint.depth_m)) < 1e-6
