"""A job whose attempt failed at its grasp point is planned elsewhere next time:
``Recover_Halt`` notes the plan's grasp point, ``Plan`` hands the job's failed points to
the planner with the target."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from states.base import RunState, StepContext
from states.faults import Fault, FaultCause
from states.plan import Plan
from states.recover import RecoverHalt
from states.services import CellPlan, JobInfo, Target
from states.table import Event


def _ctx(fault_state: str, meta: dict[str, Any], planner: Any = None) -> StepContext:
    arm = SimpleNamespace(joint_positions_rad=lambda: (0.0,) * 6)
    devices = SimpleNamespace(stop_all_now=lambda: None, outputs=lambda: None, arm=lambda r: arm)
    services: Any = SimpleNamespace(devices=devices, planner=planner, arm_roles=("picker",))
    run = RunState(
        job=JobInfo(3, "wrench", "f7d1", 1, {}),
        plan=CellPlan(ok=True, meta=meta),
        fault=Fault(FaultCause.SLIP, fault_state, "slipped during the 5.0 s hold"),
    )
    return StepContext("tools", services, run, time.monotonic() + 5.0)


@pytest.mark.parametrize(
    ("state", "noted"),
    [("Grasp_Lift", True), ("Grasp_Open", True), ("Work_Transfer_Carry", True),
     ("Perceive", False), ("Approach", False)],
)  # fmt: skip
def test_recover_notes_where_an_attempt_failed_at_its_grasp(state: str, noted: bool) -> None:
    """A fault from the descent to the carry notes the plan's grasp point under its job;
    one before the descent (nothing gripped there yet) does not."""
    ctx = _ctx(state, {"grasp_xy_m": [0.534, 0.125]})
    assert RecoverHalt().on_enter(ctx).event == Event.HALTED
    assert ctx.run.failed_grasps == ({3: [(0.534, 0.125)]} if noted else {})
    ctx.run.plan = CellPlan(ok=True)  # a plan without a grasp point (the log cell's)
    assert RecoverHalt().on_enter(ctx).event == Event.HALTED
    assert ctx.run.failed_grasps == ({3: [(0.534, 0.125)]} if noted else {})


@pytest.mark.parametrize(
    ("through", "cause", "noted"),
    [(True, FaultCause.DRIVER_FAULT, True), (False, FaultCause.DRIVER_FAULT, False),
     (True, FaultCause.TIMEOUT, False)],
)  # fmt: skip
def test_an_approach_that_runs_on_into_the_descent_notes_its_blocked_grasp(
    through: bool, cause: FaultCause, noted: bool
) -> None:
    """An approach that runs on into the descent and ends with the arm short of its goal
    (a drive fault: held up on the way down) notes the grasp point, as a blocked descent
    in ``Grasp_Open`` does; one that stops at the pregrasp, or times out, does not."""
    from drivers.base import JointPath
    from states.services import Segment

    down = JointPath(((0.1,) * 6,), 0.5, "grasp:1")
    pre = JointPath(((0.0,) * 6,), 1.0, "pregrasp:1", then=down if through else None)
    ctx = _ctx("Approach", {})
    ctx.run.plan = CellPlan(
        ok=True, approach=(Segment("picker", pre),), meta={"grasp_xy_m": [0.534, 0.125]}
    )
    ctx.run.fault = Fault(cause, "Approach", "arm settled 0.1671 rad from the goal")
    assert RecoverHalt().on_enter(ctx).event == Event.HALTED
    assert ctx.run.failed_grasps == ({3: [(0.534, 0.125)]} if noted else {})


def test_the_next_plan_of_the_job_gets_its_failed_grasp_points() -> None:
    """``Plan`` passes the job's failed points on the target; another job's are not."""
    seen: list[Target] = []

    def plan(target: Target, q_by_role: Any, done: Any) -> CellPlan:
        seen.append(target)
        return CellPlan(ok=True)

    ctx = _ctx("Grasp_Lift", {}, SimpleNamespace(plan=plan))
    ctx.run.target = Target("f8d0", "wrench", 0.7, np.eye(4), (0.2, 0.03, 0.01))
    ctx.run.failed_grasps = {3: [(0.534, 0.125)], 4: [(0.1, 0.1)]}
    assert Plan().on_enter(ctx).event == Event.PLANNED
    assert seen[-1].tried_grasps_base_m == ((0.534, 0.125),)
    ctx.run.failed_grasps = {4: [(0.1, 0.1)]}
    assert Plan().on_enter(ctx).event == Event.PLANNED
    assert seen[-1].tried_grasps_base_m == ()
