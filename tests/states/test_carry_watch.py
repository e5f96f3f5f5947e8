"""``Work_Transfer_Carry`` watches the grip: a tool lost over its own bin is delivered
(its release begun at once, booked by ``Release``), lost anywhere else it is a slip."""

from __future__ import annotations

import time
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import pytest
from carryfakes import Q_BIN, Q_LIFT, _Arm, _Jaws, _Jobs, _Planner

from drivers.base import GripperStatus, GripResult, JointPath
from states.base import RunState, StepContext
from states.services import CellPlan, GraspSpec, JobInfo, Segment
from states.table import Event
from states.work import TransferCarry, TransferRelease


def _ctx(lose_after_s: float | None, period_s: float, move_s: float = 0.4) -> StepContext:
    arm = _Arm(move_s)
    jaws = _Jaws(arm, lose_after_s)
    devices = SimpleNamespace(gripper=lambda role: jaws, arm=lambda role: arm)
    plan = CellPlan(
        ok=True,
        grasp=GraspSpec("finray", 0.12, 0.02, 20.0, 0.05, 0.03, 0.015, release_clearance_m=0.016),
        carry=(Segment("picker", JointPath((Q_BIN,), 0.3, "carry:1")),),
        release_width_m=0.12,
        meta={
            "centre_tcp_m": [0.04, 0.0, 0.01],
            "ends_tcp_m": [[-0.1, 0.0, 0.01], [0.18, 0.0, 0.01]],
        },
    )
    services: Any = SimpleNamespace(
        devices=devices,
        jobs=_Jobs(),
        planner=_Planner(),
        grip_watch_period_s=period_s,
        perceive_while_carrying=False,
        load_check=None,
    )
    job = JobInfo(7, "wrench", "obj1", 0, {})
    return StepContext("tools", services, RunState(job=job, plan=plan), time.monotonic() + 5.0)


def _recording_opens(jaws: Any) -> list[float]:
    """Replace ``jaws.open`` with one that opens at once; the widths asked, in order."""
    opened: list[float] = []

    def record(width_m: float, timeout_s: float) -> GripResult:
        opened.append(width_m)
        return GripResult(False, width_m, 0.0)

    jaws.open = record
    return opened


def test_a_tool_lost_over_its_bin_is_released_and_booked_done_once() -> None:
    """Lost in the second half of the move (the arm over the bin): the release is begun
    in the carry, the carry ends ``carried`` and ``Release`` books the job done without
    beginning the release a second time."""
    ctx = _ctx(lose_after_s=0.3, period_s=0.01)
    out = TransferCarry().on_enter(ctx)
    assert out.event == Event.CARRIED, out.fault
    svc = ctx.services
    assert svc.planner.asked == [("wrench", Q_BIN)]  # type: ignore[attr-defined]
    # The joints read twice at the loss: their speeds go along (the fake arm stands).
    assert svc.planner.speeds == [(0.0,) * 6]  # type: ignore[attr-defined]
    # And where the tool's centre and ends sit in the jaws: each must come down inside.
    assert svc.planner.footprints == [  # type: ignore[attr-defined]
        ((0.04, 0.0, 0.01), ((-0.1, 0.0, 0.01), (0.18, 0.0, 0.01)))
    ]
    assert ctx.run.job is not None
    assert ctx.run.job.release_begun
    assert not ctx.services.devices.arm("picker").stopped.is_set()  # type: ignore[attr-defined]
    out = TransferRelease().on_enter(ctx)
    assert out.event == Event.RELEASED
    assert svc.jobs.calls == [("begin_release", 7), ("finish done", 7)]  # type: ignore[attr-defined]


def test_a_tool_lost_on_the_way_stops_the_carry_and_is_a_slip_never_booked() -> None:
    """Lost in the first half (the arm still at the lift): the arm is stopped there (a
    tool wedged in the fingers is not carried on into a bin), a ``slip`` that says so
    (not the stop); no release is begun and nothing is booked."""
    ctx = _ctx(lose_after_s=0.05, period_s=0.01)
    out = TransferCarry().on_enter(ctx)
    assert ctx.services.devices.arm("picker").stopped.is_set()  # type: ignore[attr-defined]
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause.value == "slip"
    assert "not over its bin" in out.fault.detail
    assert ctx.services.planner.asked == [("wrench", Q_LIFT)]  # type: ignore[attr-defined]
    assert ctx.services.jobs.calls == []  # type: ignore[attr-defined]
    assert ctx.run.job is not None
    assert not ctx.run.job.release_begun


def test_an_unwatched_carry_calls_a_loss_at_its_end_a_slip() -> None:
    """``grip_watch_period_s = 0``: the jaws are read only after the move; a tool lost on
    the way is a ``slip`` wherever it fell (the old behaviour, kept for the fakes)."""
    ctx = _ctx(lose_after_s=0.3, period_s=0.0)
    out = TransferCarry().on_enter(ctx)
    assert out.fault is not None
    assert out.fault.cause.value == "slip"
    assert ctx.services.planner.asked == []  # type: ignore[attr-defined]
    assert ctx.services.jobs.calls == []  # type: ignore[attr-defined]


def test_a_carry_that_keeps_its_tool_is_carried() -> None:
    """No loss: carried, the watch read the jaws during the move, nothing asked."""
    ctx = _ctx(lose_after_s=None, period_s=0.01)
    out = TransferCarry().on_enter(ctx)
    assert out.event == Event.CARRIED
    assert ctx.services.devices.gripper("finray").reads > 2  # type: ignore[attr-defined]
    assert ctx.services.planner.asked == []  # type: ignore[attr-defined]


@pytest.mark.parametrize(("cause", "opens"), [("slip", True), ("timeout", False)])
def test_recover_opens_the_jaws_after_a_carry_slip_even_when_they_report_nothing(
    cause: str, opens: bool
) -> None:
    """A slip in the carry: the jaws are opened where the arm stopped although they report
    no object (a tool may still be wedged in the fingers); after another fault with
    empty jaws they are left alone."""
    from states.faults import Fault, FaultCause
    from states.recover import RecoverRelease

    ctx = _ctx(lose_after_s=0.0, period_s=0.0)
    jaws = ctx.services.devices.gripper("finray")  # type: ignore[attr-defined]
    jaws.holding = False
    ctx.services.gripper_role = "finray"  # type: ignore[misc]
    ctx.run.fault = Fault(FaultCause(cause), "Work_Transfer_Carry", "injected")
    ctx.run.diagnosis = {"holding": False}
    opened = _recording_opens(jaws)
    out = RecoverRelease().on_enter(ctx)
    assert out.event == Event.RELEASED
    assert bool(opened) is opens


def test_the_release_opens_past_what_the_jaws_hold_even_past_the_plan() -> None:
    """A tool cell's plan that opens to 40 mm over the bin, jaws holding 30 mm (a tool
    gripped where it is wider than measured): the jaws open to 30 + 16 mm, not 40; a
    plan wider than that keeps its own width; one that asks for none (the tool planner's)
    opens just past what they hold."""
    from dataclasses import replace

    wider = 0.03 + 0.016  # the tool planner's release clearance, in this plan's grasp
    for planned, expect in ((0.04, wider), (0.12, 0.12), (0.0, wider)):
        ctx = _ctx(lose_after_s=None, period_s=0.0)
        assert ctx.run.plan is not None
        ctx.run.plan = replace(ctx.run.plan, release_width_m=planned)
        jaws = ctx.services.devices.gripper("finray")  # type: ignore[attr-defined]
        opened: list[float] = []
        open_jaws = jaws.open

        def record(
            width_m: float, timeout_s: float, f: Any = open_jaws, seen: list[float] = opened
        ) -> GripResult:
            seen.append(width_m)
            return f(width_m, timeout_s)  # type: ignore[no-any-return]

        jaws.open = record
        assert TransferRelease().on_enter(ctx).event == Event.RELEASED
        assert opened == [pytest.approx(expect)]


@pytest.mark.parametrize("period_s", [0.01, 0.0])
def test_jaws_closed_far_past_the_verified_width_are_a_slip_though_they_report_contact(
    period_s: float,
) -> None:
    """Verified holding 30 mm, the jaws later at 12 mm and still "in contact" (the tool
    slid out pinched at a corner, B25 scene 11608): the watch (or the check at the end
    of an unwatched carry) calls it a slip with the widths, off the bin; nothing booked."""
    ctx = _ctx(lose_after_s=0.05, period_s=period_s)
    ctx.run.held_width_m = 0.03
    ctx.services.devices.gripper("finray").contact_when_lost = True  # type: ignore[attr-defined]
    out = TransferCarry().on_enter(ctx)
    assert out.fault is not None
    assert out.fault.cause.value == "slip"
    if period_s:
        assert ctx.services.devices.arm("picker").stopped.is_set()  # type: ignore[attr-defined]
        assert "not over its bin" in out.fault.detail
    else:
        assert "closed to 12 mm, past the 30 mm" in out.fault.detail
    assert ctx.services.jobs.calls == []  # type: ignore[attr-defined]


def test_hold_lost_reads_contact_and_the_width_it_was_verified_at() -> None:
    """No contact is lost; contact 10 mm or more short of the verified width is lost;
    a width not known (a tool held at start-up) leaves contact alone to decide."""
    from drivers.base import GripperStatus
    from states.jaws import HOLD_CLOSED_PAST_M, hold_lost

    held = 0.05
    assert hold_lost(GripperStatus(True, False, held), held) == "no contact"
    assert hold_lost(GripperStatus(True, True, held - 0.004), held) == ""
    assert "closed to 38 mm" in hold_lost(GripperStatus(True, True, 0.038), held)
    assert hold_lost(GripperStatus(True, True, held - HOLD_CLOSED_PAST_M + 1e-4), held) == ""
    assert hold_lost(GripperStatus(True, True, 0.012), None) == ""


def test_a_fin_ray_squeezing_on_after_the_verify_has_not_lost_its_tool() -> None:
    """Verified at first contact, 72 mm; a Fin Ray whose fingers deform shows its 2δ(F)
    squeeze (11.6 mm at 15 N) in its position afterwards: 60.4 mm still holds; 13 mm
    (B25 scene 11608) has lost the tool."""
    from dataclasses import replace

    from drivers.base import GripperStatus
    from states.grasp import GraspVerify
    from states.jaws import hold_lost

    ctx = _ctx(lose_after_s=None, period_s=0.0)
    assert ctx.run.plan is not None
    assert ctx.run.plan.grasp is not None
    spec = replace(ctx.run.plan.grasp, expected_width_m=0.072, squeeze_m=0.0116)
    ctx.run.plan = replace(ctx.run.plan, grasp=spec)
    jaws = ctx.services.devices.gripper("finray")  # type: ignore[attr-defined]
    jaws.status = lambda: GripperStatus(True, True, 0.072)
    assert GraspVerify().on_enter(ctx).event == Event.VERIFIED
    assert ctx.run.held_width_m == pytest.approx(0.072 - 0.0116)
    assert hold_lost(GripperStatus(True, True, 0.0604), ctx.run.held_width_m) == ""
    assert hold_lost(GripperStatus(True, True, 0.0604), 0.072) != ""  # without the squeeze
    assert hold_lost(GripperStatus(True, True, 0.013), ctx.run.held_width_m) != ""


@pytest.mark.parametrize(("q", "booked"), [("bin", True), ("lift", False)])
def test_a_carry_stopped_over_its_own_bin_delivers_the_tool_recover_lets_go(
    q: str, booked: bool
) -> None:
    """A carry that faulted (the arm stopped short) with the tool still held: where the
    arm then stands over the job's own bin, Recover's opening delivers it and the job is
    booked done (begun, then completed); anywhere else nothing is booked."""
    from carryfakes import Q_BIN, Q_LIFT

    from states.faults import Fault, FaultCause
    from states.recover import RecoverRelease

    ctx = _ctx(lose_after_s=None, period_s=0.0)
    arm = ctx.services.devices.arm("picker")  # type: ignore[attr-defined]
    arm.q = Q_BIN if q == "bin" else Q_LIFT
    ctx.services.gripper_role = "finray"  # type: ignore[misc]
    ctx.run.fault = Fault(FaultCause.DRIVER_FAULT, "Work_Transfer_Carry", "arm settled short")
    ctx.run.diagnosis = {"holding": True}
    out = RecoverRelease().on_enter(ctx)
    assert out.event == Event.RELEASED
    calls = ctx.services.jobs.calls  # type: ignore[attr-defined]
    assert calls == ([("begin_release", 7), ("complete_release", 7)] if booked else [])


@pytest.mark.parametrize(
    ("clearance_m", "planned_m", "now_m", "opens_to_m"),
    [
        (0.016, 0.037, 0.0367, 0.0527),  # stopped at the opening: 16 mm past it
        (0.016, 0.066, 0.0691, 0.0851),  # pushed wider than the plan: never closes
        (0.016, 0.080, 0.030, 0.080),  # closed well inside it: the plan's opening
        (0.030, 0.10, 0.095, 0.125),  # a grasp with another clearance (the log cell's)
        (None, None, 0.030, 0.060),  # no plan: the default clearance past where they stand
    ],
)
def test_recover_lets_go_past_where_the_jaws_stand(
    clearance_m: float | None, planned_m: float | None, now_m: float, opens_to_m: float
) -> None:
    """A fault at the grasp with the jaws stopped at (or pushed past) the plan's opening:
    Recover opens them the grasp's release clearance past where they stand, not back to
    the plan (which left them where they were, or closed them further)."""
    from states.faults import Fault, FaultCause
    from states.recover import RecoverRelease

    ctx = _ctx(lose_after_s=None, period_s=0.0)
    if planned_m is None or clearance_m is None:
        ctx.run.plan = None
    else:
        assert ctx.run.plan is not None
        assert ctx.run.plan.grasp is not None
        grasp = replace(ctx.run.plan.grasp, open_width_m=planned_m, release_clearance_m=clearance_m)
        ctx.run.plan = replace(ctx.run.plan, grasp=grasp)
    jaws = ctx.services.devices.gripper("finray")  # type: ignore[attr-defined]
    jaws.status = lambda: GripperStatus(True, True, now_m)
    ctx.services.gripper_role = "finray"  # type: ignore[misc]
    ctx.run.fault = Fault(FaultCause.COORDINATE_DRIFT, "Grasp_Verify", "held width")
    ctx.run.diagnosis = {"holding": True}
    opened = _recording_opens(jaws)
    out = RecoverRelease().on_enter(ctx)
    assert out.event == Event.RELEASED, out.fault
    assert opened == [pytest.approx(opens_to_m)]


class _BlockedArm:
    """Wraps the fakes' arm: records each path; ``blocked`` labels settle short."""

    def __init__(self, arm: Any, blocked: tuple[str, ...] = ()) -> None:
        self.arm, self.blocked = arm, blocked
        self.labels: list[str] = []

    def move_path(self, path: JointPath, timeout_s: float) -> Any:
        from drivers.base import MotionOutcome, MotionResult

        self.labels.append(path.label.split(":")[0])
        if path.label.split(":")[0] in self.blocked:
            return MotionResult(MotionOutcome.FAULT, self.arm.q, 0.1, "arm settled 0.4 rad short")
        self.arm.q = path.waypoints_rad[-1]
        return MotionResult(MotionOutcome.FINISHED, self.arm.q, 0.1, "")

    def joint_positions_rad(self) -> Any:
        return self.arm.joint_positions_rad()


@pytest.mark.parametrize(
    ("where", "blocked", "moves", "ends"),
    [
        ("between", (), ["retrace"], "lift"),  # back to the lift's end, no retreat
        ("bin", (), ["retreat"], "bin"),  # over its own bin: let go there
        ("between", ("retrace",), ["retrace", "retreat"], "between"),  # the way back blocked
    ],
)
def test_a_carry_stopped_short_with_its_tool_goes_back_the_way_it_came(
    where: str, blocked: tuple[str, ...], moves: list[str], ends: str
) -> None:
    """A carry that settled short, its tool held and not over its bin: ``Recover_Retreat``
    takes the arm back to the lift's end, where the tool was picked, not up from where it
    stopped (``Recover_Release`` lets go where the arm then stands). Over its own bin, or
    where the way back is blocked as well, the retreat goes up from where it stands."""
    from states.faults import Fault, FaultCause
    from states.recover import RecoverRetreat

    q_between = (0.5,) * 6
    ctx = _ctx(lose_after_s=None, period_s=0.0)
    assert ctx.run.plan is not None
    ctx.run.plan = replace(
        ctx.run.plan, lift=(Segment("picker", JointPath((Q_LIFT,), 0.3, "lift:1")),)
    )
    arm = ctx.services.devices.arm("picker")  # type: ignore[attr-defined]
    arm.q = Q_BIN if where == "bin" else q_between
    moving = _BlockedArm(arm, blocked)
    ctx.services.devices.arm = lambda role: moving  # type: ignore[attr-defined]
    ctx.services.arm_roles = ("picker",)  # type: ignore[misc]
    ctx.services.gripper_role = "finray"  # type: ignore[misc]
    ctx.services.planner.retreat = lambda role, q: (  # type: ignore[attr-defined]
        Segment(role, JointPath((q,), 0.3, "retreat")),
    )
    ctx.run.fault = Fault(FaultCause.DRIVER_FAULT, "Work_Transfer_Carry", "arm settled short")
    ctx.run.diagnosis = {"holding": True}
    out = RecoverRetreat().on_enter(ctx)
    assert out.event == Event.RETREATED, out.fault
    assert moving.labels == moves
    assert arm.q == {"lift": Q_LIFT, "bin": Q_BIN, "between": q_between}[ends]
