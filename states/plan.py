"""``Plan``: turn the chosen target into motions, a grasp and the work steps."""

from __future__ import annotations

from dataclasses import replace

from common.errors import DriverError, PlanningError
from drivers.base import as_q_tuple
from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.services import NOTHING_DONE
from states.table import Event


class Plan(State):
    """Ask the planner for a full plan; no plan is the planner's cause (IK, collision)."""

    path = "Plan"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Plan from the arms' current joints, less the work the job book holds as done
        (only the rest, for an object already held at start-up: a tool's carry, a log's
        joints not yet cut and its carry)."""
        target, job = ctx.run.target, ctx.run.job
        resume_label = job.label if ctx.run.resuming and job is not None else None
        if target is None and resume_label is None:
            return self.fail(FaultCause.PERCEPTION_MISS, "no target to plan for")
        devices = ctx.services.devices
        planner = ctx.services.planner
        try:
            q_by_role = {
                role: as_q_tuple(devices.arm(role).joint_positions_rad())
                for role in ctx.services.arm_roles
            }
            done = job.done if job is not None else NOTHING_DONE
            if resume_label is not None:
                plan = planner.resume_transfer(resume_label, q_by_role, done)
            elif target is not None:
                tried = ctx.run.failed_grasps.get(job.id, []) if job is not None else []
                if tried:
                    target = replace(target, tried_grasps_base_m=tuple(tried))
                plan = planner.plan(target, q_by_role, done)
        except DriverError as exc:
            return self.fail(FaultCause.DRIVER_FAULT, str(exc))
        except PlanningError as exc:
            return self.fail(FaultCause.IK_UNREACHABLE, str(exc))
        if not plan.ok:
            return self.fail(plan.cause or FaultCause.IK_UNREACHABLE, plan.reason)
        ctx.run.plan = plan
        ctx.run.joint_index = 0
        resumed = resume_label is not None
        if plan.hold and job is not None and not resumed:
            ctx.services.jobs.hold_grasp(job.id, plan.hold)  # a restart holding it resumes
        meta = {"joints_done": list(done.joints), **plan.meta}
        self.log.info("plan_made", grasp=plan.grasp_label, joints=len(plan.mill),
                      resumed=resumed, **meta)  # fmt: skip
        if resumed:
            ctx.run.resuming = False
            return Outcome(Event.RESUME_MILLING if plan.mill else Event.RESUME_PLANNED)
        return Outcome(Event.PLANNED)
