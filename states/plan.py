"""``Plan``: turn the chosen target into motions, a grasp and the work steps."""

from __future__ import annotations

from common.errors import DriverError, PlanningError
from drivers.base import as_q_tuple
from states.base import Outcome, State, StepContext
from states.faults import FaultCause


class Plan(State):
    """Ask the planner for a full plan; no plan is the planner's cause (IK, collision)."""

    path = "Plan"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Plan from the arms' current joints."""
        target = ctx.run.target
        if target is None:
            return self.fail(FaultCause.PERCEPTION_MISS, "no target to plan for")
        devices = ctx.services.devices
        try:
            q_by_role = {
                role: as_q_tuple(devices.arm(role).joint_positions_rad())
                for role in ctx.services.arm_roles
            }
            plan = ctx.services.planner.plan(target, q_by_role)
        except DriverError as exc:
            return self.fail(FaultCause.DRIVER_FAULT, str(exc))
        except PlanningError as exc:
            return self.fail(FaultCause.IK_UNREACHABLE, str(exc))
        if not plan.ok:
            return self.fail(plan.cause or FaultCause.IK_UNREACHABLE, plan.reason)
        ctx.run.plan = plan
        ctx.run.joint_index = 0
        self.log.info("plan_made", grasp=plan.grasp_label, joints=len(plan.mill), **plan.meta)
        return Outcome("planned")
