"""``Grasp``: ``Open → Close → Verify → Lift`` (paper 001's success test: lift, hold, no slip).

The substates live together here because they share the grasp spec and its checks.
"""

from __future__ import annotations

import time
from abc import abstractmethod

from drivers.base import Gripper, GripperStatus
from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.jaws import hold_lost
from states.services import CellPlan, GraspSpec
from states.table import Event


def _spec(ctx: StepContext) -> GraspSpec | None:
    return ctx.run.plan.grasp if ctx.run.plan is not None else None


class _GripperStep(State):
    """A grasp substate that works with the plan's grasp spec and its gripper."""

    def on_enter(self, ctx: StepContext) -> Outcome:
        """The plan's grasp and its gripper, then ``step``."""
        plan, spec = ctx.run.plan, _spec(ctx)
        if plan is None or spec is None:
            return self.fail(FaultCause.COORDINATE_DRIFT, "no grasp in the plan")
        return self.step(ctx, plan, spec, ctx.services.devices.gripper(spec.gripper_role))

    @abstractmethod
    def step(self, ctx: StepContext, plan: CellPlan, spec: GraspSpec, g: Gripper) -> Outcome:
        """Do the substate's step with the gripper ``g`` that ``spec`` names."""


class GraspOpen(_GripperStep):
    """Open the jaws at the pregrasp, then descend onto the object with them open: the
    arm never comes down on an object with closed jaws (a slip may have left them shut).
    Jaws the ``Approach`` opened to this plan's width already are not opened again; an
    approach that ran on down to the grasp with them open leaves nothing to do."""

    path = "Grasp_Open"

    def step(self, ctx: StepContext, plan: CellPlan, spec: GraspSpec, g: Gripper) -> Outcome:
        """Open (unless the approach did), then run the plan's descent."""
        opened_m, ctx.run.opened_in_approach_m = ctx.run.opened_in_approach_m, None
        descended, ctx.run.descended_in_approach = ctx.run.descended_in_approach, False
        if descended:  # the approach opened the jaws and ran on down to the grasp
            return Outcome(Event.OPENED)
        if opened_m is None or opened_m < spec.open_width_m:
            _, fault = self.driver_call(ctx, lambda: g.open(spec.open_width_m, ctx.remaining_s()))
            if fault:
                return fault
        fault = self.run_segments(ctx, plan.descend)
        return fault or Outcome(Event.OPENED)


class GraspClose(_GripperStep):
    """Close with the planned force."""

    path = "Grasp_Close"

    def step(self, ctx: StepContext, plan: CellPlan, spec: GraspSpec, g: Gripper) -> Outcome:
        """Close on the object."""
        res, fault = self.driver_call(
            ctx,
            lambda: g.grip(spec.grasp_width_m, spec.force_n, spec.speed_m_s, ctx.remaining_s()),
        )
        if fault:
            return fault
        self.log.info(
            "gripper_closed",
            object_detected=res.object_detected,
            width_m=round(res.width_m, 4),
            force_n=round(res.force_n, 2),
        )
        return Outcome(Event.CLOSED)


class GraspVerify(_GripperStep):
    """The jaws must rest on something of the expected width."""

    path = "Grasp_Verify"

    def step(self, ctx: StepContext, plan: CellPlan, spec: GraspSpec, g: Gripper) -> Outcome:
        """Check contact and width."""
        st, fault = self.driver_call(ctx, g.status)
        if fault:
            return fault
        assert isinstance(st, GripperStatus)
        if not st.object_detected:
            return self.fail(FaultCause.COORDINATE_DRIFT, "jaws closed on nothing")
        if abs(st.width_m - spec.expected_width_m) > spec.width_tolerance_m:
            return self.fail(
                FaultCause.COORDINATE_DRIFT,
                f"held width {st.width_m * 1e3:.1f} mm, expected "
                f"{spec.expected_width_m * 1e3:.1f} ± {spec.width_tolerance_m * 1e3:.1f} mm",
            )
        # The narrowest the jaws may read while they hold it: the squeeze may go on.
        ctx.run.held_width_m = st.width_m - spec.squeeze_m
        self.log.info("grasp_verified", width_m=round(st.width_m, 4))
        return Outcome(Event.VERIFIED)


class GraspLift(State):
    """Lift (20 cm for tools), hold for the configured time, and check for slip."""

    path = "Grasp_Lift"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Lift and hold."""
        plan = ctx.run.plan
        spec = _spec(ctx)
        if plan is None or spec is None:
            return self.fail(FaultCause.COORDINATE_DRIFT, "no plan to lift with")
        fault = self.run_segments(ctx, plan.lift)
        if fault:
            return fault
        devices = ctx.services.devices
        if ctx.services.hold_s > 0:
            t0 = time.monotonic()
            held, fault = self.driver_call(
                ctx, lambda: devices.hold(spec.gripper_role, ctx.services.hold_s)
            )
            # The hold is paper 001's success test, not part of its task time: say how long.
            self.log.info("tool_held", held_s=round(time.monotonic() - t0, 3), held=bool(held))
            if fault:
                return fault
            if not held:
                return self.fail(
                    FaultCause.SLIP, f"slipped during the {ctx.services.hold_s} s hold"
                )
        st, fault = self.driver_call(ctx, devices.gripper(spec.gripper_role).status)
        if fault:
            return fault
        lost = hold_lost(st, ctx.run.held_width_m)
        if lost:
            return self.fail(FaultCause.SLIP, f"object lost while lifting: {lost}")
        return Outcome(Event.LIFTED)
