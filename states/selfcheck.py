"""``SelfCheck``: paper 001's S0 — arm state, gripper open-close test, one camera frame.

Entered at start-up, after an emergency-stop reset and after every restart: a restart
never assumes anything about the world. It asks: a tool cell whose gripper holds an
object while the job a crash left active is pending again was killed mid-transfer, so
that job goes on from its carry (``holding_at_start`` → ``Plan`` → ``Work_Transfer``)
instead of the object being dropped wherever the arm stands. A log held mid-milling is
not resumed (which pockets are cut is not known): Recover handles it as before.
"""

from __future__ import annotations

from states.base import Outcome, State, StepContext
from states.faults import FaultCause


class SelfCheck(State):
    """Run the device self-test; a failing device is a ``driver_fault``."""

    path = "SelfCheck"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Check each device and log the table."""
        checks = ctx.services.devices.self_check(timeout_s=ctx.remaining_s())
        for c in checks:
            self.log.info("self_check_item", device=c.device, ok=c.ok, detail=c.detail)
        bad = [c for c in checks if not c.ok]
        if bad:
            return self.fail(
                FaultCause.DRIVER_FAULT, "; ".join(f"{c.device}: {c.detail}" for c in bad)
            )
        return self._resume_held(ctx) or Outcome("self_check_passed")

    def _resume_held(self, ctx: StepContext) -> Outcome | None:
        svc = ctx.services
        if ctx.cell != "tools" or not svc.gripper_role:
            return None
        job = svc.jobs.interrupted()
        if job is None:
            return None
        st, fault = self.driver_call(ctx, svc.devices.gripper(svc.gripper_role).status)
        if fault:
            return fault
        if not st.object_detected:
            return None
        ctx.run.job = svc.jobs.activate(job.id, None)
        ctx.run.resuming = True
        self.log.warning("holding_at_start", job_id=job.id, label=job.label,
                         width_mm=round(st.width_m * 1e3, 1))  # fmt: skip
        return Outcome("holding_at_start")
