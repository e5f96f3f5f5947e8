"""``Recover``: ``Halt → Diagnose → Retreat → Release → Rehome``, then the policy's action.

The action comes from the policy table (cause → ``retry_perceive | regrasp | rehome |
skip_job | halt``); an operator ``skip`` forces ``skip_job``. A job whose attempts are
spent is skipped or failed as the policy says. A fault inside ``Recover`` itself ends
in ``Failed`` (the dispatcher's ``abort``): the cell then needs an operator.
"""

from __future__ import annotations

import functools
from dataclasses import replace

from drivers.base import JointPath, as_q_tuple
from states.base import Outcome, State, StepContext
from states.faults import Fault, FaultCause, RecoveryAction
from states.services import CellPlan, JobStatus, Segment
from states.table import Event

A = RecoveryAction


def decide_action(ctx: StepContext) -> RecoveryAction | str:
    """The policy's action for the current fault, after the budget and operator overrides."""
    fault = ctx.run.fault
    policy = ctx.services.policy
    if ctx.run.forced_action is not None:
        return RecoveryAction(ctx.run.forced_action)
    if fault is None:
        return A.REHOME
    action = policy.actions[fault.cause]
    job = ctx.run.job
    if job is None:
        if action in (A.SKIP_JOB, A.REGRASP):
            action = A.REHOME
        if ctx.run.jobless_faults > policy.max_attempts_per_job:
            return A.HALT
        return action
    if action in (A.RETRY_PERCEIVE, A.REGRASP, A.REHOME) and (
        job.spent_attempts >= policy.max_attempts_per_job
    ):
        return policy.on_budget_spent  # "skip_job" or "fail_job"
    return action


class RecoverHalt(State):
    """Stop everything that moves; the spindle too."""

    path = "Recover_Halt"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Halt."""
        devices = ctx.services.devices
        devices.stop_all_now()
        out = devices.outputs()
        if out is not None:
            for name, on in out.outputs().items():
                if on:
                    self.driver_call(ctx, functools.partial(out.set_output, name, False))
        fault = ctx.run.fault
        self._note_failed_grasp(ctx)
        self.log.warning(
            "recovery_started",
            cause=fault.cause.value if fault else None,
            from_state=fault.state if fault else None,
            detail=fault.detail if fault else "",
        )
        return Outcome(Event.HALTED)

    @staticmethod
    def _note_failed_grasp(ctx: StepContext) -> None:
        """A fault from the descent to the carry ends an attempt gripped (or about to
        grip) at the plan's grasp point: the job's next plan tries other places first."""
        fault, job, plan = ctx.run.fault, ctx.run.job, ctx.run.plan
        if fault is None or job is None or plan is None or not _at_a_grasp(fault, plan):
            return
        xy = plan.meta.get("grasp_xy_m")
        if isinstance(xy, (list, tuple)) and len(xy) == 2:
            ctx.run.failed_grasps.setdefault(job.id, []).append((float(xy[0]), float(xy[1])))


def _at_a_grasp(fault: Fault, plan: CellPlan) -> bool:
    """Whether ``fault`` ended an attempt at ``plan``'s grasp point (``AT_A_GRASP``), or
    stopped an approach that runs on into the descent (``JointPath.then``): an arm that
    settled short of the goal there was, as a rule, held up on its way down (B34gt scene
    14304: a drill's descent, blocked three times, was tried three times at one station
    while the blocked descents were the approach's)."""
    if fault.state in AT_A_GRASP:
        return True
    return (
        fault.state == "Approach"
        and fault.cause is FaultCause.DRIVER_FAULT
        and any(seg.path.then is not None for seg in plan.approach)
    )


class RecoverDiagnose(State):
    """Is something held? Which action does the policy take?"""

    path = "Recover_Diagnose"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Read the gripper and decide."""
        holding: bool | None = None
        role = ctx.services.gripper_role
        if role:
            st, fault = self.driver_call(ctx, ctx.services.devices.gripper(role).status)
            holding = None if fault else bool(st.object_detected)
        if holding is False:  # a fault after the jaws opened over the bin: delivered
            _book_begun_release(self, ctx, "released over its bin; booked in Recover")
        action = decide_action(ctx)
        value = action.value if isinstance(action, RecoveryAction) else action
        ctx.run.diagnosis = {"holding": holding, "action": value}
        self.log.info("recovery_diagnosed", holding=holding, action=value)
        return Outcome(Event.DIAGNOSED)


def _book_begun_release(state: State, ctx: StepContext, note: str) -> None:
    """Book done the current job if its release over the bin had begun; it is delivered."""
    job = ctx.run.job
    if job is None or not job.release_begun:
        return
    ctx.services.jobs.complete_release(job.id, note)
    state.log.info("release_completed_in_recovery", job_id=job.id, label=job.label)
    ctx.run.clear_job()


def _arms_moved(ctx: StepContext) -> bool:
    """False when the fault came before any motion (``Init``, ``SelfCheck``)."""
    f = ctx.run.fault
    return not (f is not None and f.state in BEFORE_MOTION)


BEFORE_MOTION = ("Init", "SelfCheck")
# Faults raised with the jaws closed at the bed and the arm not yet lifted: what they
# hold is not the planned grip (a neighbour, a stone, the tool at the wrong width). It
# is let go there, before the arm rises: rising with it drags it along, or, pinned under
# the heap, stops the arm (B23 scene 11306: the retreat settled 25 mrad short, the cell
# failed with four tools on the bed).
AT_THE_GRASP = ("Grasp_Close", "Grasp_Verify")
# Faults in these states end an attempt at its plan's grasp point (the descent blocked,
# the jaws closed on the wrong width, the tool slipped in the lift, the hold or the carry).
AT_A_GRASP = ("Grasp_Open", *AT_THE_GRASP, "Grasp_Lift", "Work_Transfer_Carry")


class RecoverRetreat(State):
    """Back every arm away from where it stopped."""

    path = "Recover_Retreat"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Retreat (first letting go of what the jaws closed on at the grasp)."""
        if not _arms_moved(ctx):
            return Outcome(Event.RETREATED)
        f = ctx.run.fault
        holding = ctx.run.diagnosis.get("holding") is not False
        if f is not None and f.state in AT_THE_GRASP and holding and ctx.services.gripper_role:
            fault = self.open_to_let_go(ctx, ctx.services.gripper_role)
            if fault:
                return fault
            self.log.info("recovery_let_go_before_retreat", from_state=f.state)
        retraced = self._retrace_carry(ctx)
        if isinstance(retraced, Outcome):
            return retraced
        for role in ctx.services.arm_roles:
            if role == retraced:
                continue
            q, fault = self.driver_call(ctx, ctx.services.devices.arm(role).joint_positions_rad)
            if fault:
                return fault
            fault = self.run_segments(ctx, ctx.services.planner.retreat(role, as_q_tuple(q)))
            if fault:
                return fault
        return Outcome(Event.RETREATED)

    def _retrace_carry(self, ctx: StepContext) -> str | Outcome | None:
        """A tool carry the arm could not finish (it settled short: it met something),
        the tool still held and not over its own bin: back the way it came, to the end of
        the lift over where the tool was picked (``Recover_Release`` then sets it back on
        the bed, and the job is looked for again). Opened where the arm stood, the tool
        fell beside a bin with no job for it, and its job took another tool (B58gt scene
        21509); driven home, the tool held, the arm met the cell again (B59 scene 21907).
        Returns the role that went back; None where this does not apply, or where the way
        back was blocked as well (the tool is then let go where the arm stands, as before);
        an ``Outcome`` for any other fault on the way."""
        f, job, plan = ctx.run.fault, ctx.run.job, ctx.run.plan
        if (ctx.cell != "tools" or f is None or f.state != "Work_Transfer_Carry"
                or f.cause is not FaultCause.DRIVER_FAULT
                or ctx.run.diagnosis.get("holding") is not True
                or job is None or job.release_begun or plan is None
                or not plan.lift or not plan.carry):  # fmt: skip
            return None
        carry = plan.carry[0]
        role = carry.role
        q, fault = self.driver_call(ctx, ctx.services.devices.arm(role).joint_positions_rad)
        if fault:
            return fault
        if ctx.services.planner.drops_into(job.label, role, as_q_tuple(q)):
            return None  # over its own bin: let go there (``Recover_Release``)
        back = JointPath(
            (plan.lift[-1].path.waypoints_rad[-1],),
            carry.path.max_speed_scale,
            f"retrace:{job.id}",
            carry.path.max_accel_scale,
        )
        fault = self.run_segments(ctx, (Segment(role, back),))
        if fault is None:
            self.log.info("carry_retraced", job_id=job.id, label=job.label)
            return role
        if fault.fault is not None and fault.fault.cause is FaultCause.DRIVER_FAULT:
            self.log.warning("carry_retrace_stopped", job_id=job.id, detail=fault.fault.detail)
            return None
        return fault


class RecoverRelease(State):
    """Open the gripper if it holds something (or cannot say), and after a slip in the
    carry even when it reports nothing: a tool that lost contact may still be wedged in
    the fingers, and must fall here, not ride home with the arm."""

    path = "Recover_Release"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Release."""
        role = ctx.services.gripper_role
        f = ctx.run.fault
        dragging = f is not None and f.cause is FaultCause.SLIP and f.state.startswith("Work_")
        if role and (ctx.run.diagnosis.get("holding") is not False or dragging):
            if ctx.run.diagnosis.get("holding") is True:
                self._over_its_bin(ctx)
            fault = self.open_to_let_go(ctx, ctx.services.gripper_role)
            if fault:
                return fault
            self.log.info("recovery_released")
            # Straight up from over its bin (Retreat): the tool fell into the bin.
            _book_begun_release(self, ctx, "released over its bin in Recover")
        return Outcome(Event.RELEASED)

    def _over_its_bin(self, ctx: StepContext) -> None:
        """A tool carry stopped short (the arm met something, or a fault on the way) and
        the retreat left the held tool over its own bin: opening there delivers it, so
        its release is begun in the book first and booked with the opening (B30 scene
        13108: a hammer let go here fell into its bin, and the job then delivered a
        second hammer; the book had one)."""
        f, job, plan = ctx.run.fault, ctx.run.job, ctx.run.plan
        if (ctx.cell != "tools" or f is None or not f.state.startswith("Work_Transfer")
                or job is None or job.release_begun or plan is None or not plan.carry):  # fmt: skip
            return
        arm_role = plan.carry[0].role
        q, fault = self.driver_call(ctx, ctx.services.devices.arm(arm_role).joint_positions_rad)
        if fault or not ctx.services.planner.drops_into(job.label, arm_role, as_q_tuple(q)):
            return
        ctx.services.jobs.begin_release(job.id)
        ctx.run.job = replace(job, release_begun=True)
        self.log.info("release_over_its_bin_in_recovery", job_id=job.id, label=job.label)


class RecoverRehome(State):
    """Go home (unless regrasping), then book the job as the action says."""

    path = "Recover_Rehome"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Rehome and route."""
        action = str(ctx.run.diagnosis.get("action", A.REHOME.value))
        if action != A.REGRASP.value and _arms_moved(ctx):
            for role in ctx.services.arm_roles:
                q, fault = self.driver_call(ctx, ctx.services.devices.arm(role).joint_positions_rad)
                if fault:
                    return fault
                fault = self.run_segments(ctx, ctx.services.planner.home(role, as_q_tuple(q)))
                if fault:
                    return fault
        jobs = ctx.services.jobs
        job = ctx.run.job
        what_ended: Fault | str = ctx.run.fault or ""
        ctx.run.forced_action = None
        self.log.info("recovery_done", action=action, job_id=job.id if job else None)
        if action == A.REGRASP.value and job is not None and ctx.run.target is not None:
            ctx.run.job = jobs.count_attempt(job.id)
            return Outcome(Event.TO_PLAN)
        if job is not None:
            if action in (A.SKIP_JOB.value, "skip_job"):
                jobs.finish(job.id, JobStatus.SKIPPED, None, "", what_ended)
            elif action in ("fail_job", A.HALT.value):
                jobs.finish(job.id, JobStatus.FAILED, None, "", what_ended)
            else:
                jobs.requeue(job.id, what_ended)
        ctx.run.clear_job()
        if action == A.HALT.value:
            return Outcome(Event.TO_FAILED)
        origin = ctx.run.fault.state if ctx.run.fault else ""
        if origin == "Init":
            return Outcome(Event.TO_INIT)
        if origin == "SelfCheck":
            return Outcome(Event.TO_SELFCHECK)
        return Outcome(Event.TO_PERCEIVE)


__all__ = [
    "FaultCause",
    "RecoverDiagnose",
    "RecoverHalt",
    "RecoverRehome",
    "RecoverRelease",
    "RecoverRetreat",
    "decide_action",
]
