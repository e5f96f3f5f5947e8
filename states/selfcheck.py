"""``SelfCheck``: paper 001's S0 — arm state, gripper open-close test, one camera frame.

Entered at start-up, after an emergency-stop reset and after every restart: a restart
never assumes anything about the world. It asks: a tool cell whose gripper holds an
object while the job a crash left active is pending again was killed mid-transfer, so
that job goes on (``holding_at_start`` → ``Plan``) instead of the object being dropped
wherever the arm stands: a tool from its carry (``Work_Transfer``), a log with its next
joint not booked cut (``Work_Mill_Present``, planned from the grasp the job book kept),
its milling robot homed first. A job killed after its release began
(``Jobs.begin_release``) is booked done when the jaws are empty: its object left them
over its drop point. A log found not held goes back to the queue with its pockets
booked: the next plan for it leaves them out.

An arm found away from its home (a restart finds it where it stopped, over the bed,
perhaps between its open fingers and a tool) first goes straight up and home, jaws
as they are: the open-close test then closes on air, and Perceive sees the bed.
"""

from __future__ import annotations

import time

import numpy as np

from common.errors import DriverError
from drivers.base import Arm, JointPath, JointTorqueSensing, as_q_tuple
from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.services import LoadCheck, Segment
from states.table import Event
from states.weigh import NOT_AT_REST, at_rest

AT_HOME_RAD = 1e-2  # an arm closer than this (every joint) to its home is there
TARE_PASSES = 2  # sweeps of the tare poses before the empty arm is left unlearnt


class SelfCheck(State):
    """Run the device self-test; a failing device is a ``driver_fault``."""

    path = "SelfCheck"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Clear the arms, check each device and log the table."""
        holding = self._holding(ctx)
        # Holding, the gripper's arm (the first role) stays where it is; the other arms
        # (the log cell's milling robot, stopped mid-cut perhaps) go up and home first.
        roles = ctx.services.arm_roles[1:] if holding else ctx.services.arm_roles
        segments, fault = self._clearance(ctx, roles)
        if fault:
            return fault
        if segments:
            self.log.warning("arm_away_from_home", moves=[s.path.label for s in segments])
            fault = self.run_segments(ctx, segments)
            if fault:
                return fault
        checks = ctx.services.devices.self_check(timeout_s=ctx.remaining_s())
        for c in checks:
            self.log.info("self_check_item", device=c.device, ok=c.ok, detail=c.detail)
        bad = [c for c in checks if not c.ok]
        if bad:
            return self.fail(
                FaultCause.DRIVER_FAULT, "; ".join(f"{c.device}: {c.detail}" for c in bad)
            )
        resumed = self._resume_held(ctx)
        if resumed is not None:
            return resumed
        if not holding:
            fault = self._learn_empty_arm(ctx)
            if fault:
                return fault
        return Outcome(Event.SELF_CHECK_PASSED)

    def _learn_empty_arm(self, ctx: StepContext) -> Outcome | None:
        """Read the empty picker at rest at each of its tare poses and learn what it
        holds itself (``LoadModel.learn_empty_arm``), then home: a lifted tool is then
        weighed where the arm was never read empty (``Grasp_Lift``). Once a process; a
        pose the arm stops short of, or a read that fails, ends the sweep (what was read
        is learnt from), never the run. Reads the fit does not explain are read again,
        ``TARE_PASSES`` sweeps in all: one sweep's 0.49 N m rms, over the fit's 0.3, left
        a whole run unweighed (B78 scene 27102: a screwdriver went into the hammer bin
        that the lift's weighing would have sent to its own)."""
        svc = ctx.services
        check = svc.load_check
        if (check is None or not check.weigh_lift or ctx.cell != "tools"
                or not svc.arm_roles or ctx.run.empty_arm_learnt):  # fmt: skip
            return None
        role = svc.arm_roles[0]
        arm = svc.devices.arm(role)
        poses = check.model.tare_poses(role)
        if not isinstance(arm, JointTorqueSensing) or not poses:
            return None
        ctx.run.empty_arm_learnt = True
        if self._kept_empty_arm(check, role, arm):
            return None
        for sweep in range(1, TARE_PASSES + 1):
            t0 = time.monotonic()
            swept = self._tare_sweep(ctx, role, arm, poses)
            if isinstance(swept, Outcome):
                return swept
            qs, taus, why = swept
            fit = check.model.learn_empty_arm(role, qs, taus)
            self.log.info("empty_arm_learnt" if fit.ok else "empty_arm_not_learnt",
                          poses=fit.poses, of=len(poses), rms_nm=round(fit.rms_nm, 4),
                          detail="; ".join(d for d in (why, fit.detail) if d), sweep=sweep,
                          duration_s=round(time.monotonic() - t0, 2))  # fmt: skip
            if fit.ok or why:  # learnt, or a pose the arm cannot reach: no second sweep
                return None
        return None

    def _tare_sweep(
        self, ctx: StepContext, role: str, arm: Arm, poses: tuple[tuple[float, ...], ...]
    ) -> tuple[tuple[tuple[float, ...], ...], tuple[tuple[float, ...], ...], str] | Outcome:
        """One sweep of the tare poses, then home: the joints and torques read at rest at
        each, and why the sweep ended early ("" when it did not); a fault of the moves."""
        qs: list[tuple[float, ...]] = []
        taus: list[tuple[float, ...]] = []
        why = ""
        for i, q in enumerate(poses):
            move = Segment(role, JointPath((q,), 1.0, f"tare:{i}", free=True))
            fault = self.run_segments(ctx, (move,))
            if fault is not None:
                if fault.fault is None or fault.fault.cause is not FaultCause.DRIVER_FAULT:
                    return fault
                why = f"tare pose {i}: {fault.fault.detail}"
                break
            read = at_rest(arm)
            if isinstance(read, tuple):
                qs.append(read[0])
                taus.append(read[1])
            elif read != NOT_AT_REST:
                why = f"tare pose {i}: {read}"
                break
        q_now, fault = self.driver_call(ctx, arm.joint_positions_rad)
        if fault:
            return fault
        fault = self.run_segments(ctx, ctx.services.planner.home(role, as_q_tuple(q_now)))
        if fault:
            return fault
        return tuple(qs), tuple(taus), why

    def _kept_empty_arm(self, check: LoadCheck, role: str, arm: Arm) -> bool:
        """One read at rest where the arm stands (home): True when the empty arm an
        earlier run learnt explains it (it is kept, not learnt again)."""
        read = at_rest(arm)
        if isinstance(read, str):
            self.log.warning("empty_arm_not_checked", reason=read)
            return False
        if not check.model.empty_arm_checks(role, *read):
            return False
        self.log.info("empty_arm_kept", role=role)
        return True

    def _holding(self, ctx: StepContext) -> bool:
        """True when the gripper reports an object (it is carried on, not homed first)."""
        svc = ctx.services
        if not svc.gripper_role:
            return False
        try:
            return bool(svc.devices.gripper(svc.gripper_role).status().object_detected)
        except DriverError:
            return False  # the device check below says what is wrong

    def _clearance(
        self, ctx: StepContext, roles: tuple[str, ...]
    ) -> tuple[tuple[Segment, ...], Outcome | None]:
        """Retreat and home moves of each of ``roles``' arms that is away from its home."""
        svc = ctx.services
        out: list[Segment] = []
        for role in roles:
            q, fault = self.driver_call(ctx, svc.devices.arm(role).joint_positions_rad)
            if fault:
                return (), fault
            q_now = as_q_tuple(q)
            home = svc.planner.home(role, q_now)
            if not home:
                continue
            q_home = np.asarray(home[-1].path.waypoints_rad[-1], dtype=np.float64)
            if q_home.shape == np.shape(q_now) and np.max(np.abs(q_home - q_now)) < AT_HOME_RAD:
                continue
            up = svc.planner.retreat(role, q_now)
            q_up = up[-1].path.waypoints_rad[-1] if up else q_now
            out += [*up, *svc.planner.home(role, tuple(q_up))]
        return tuple(out), None

    def _resume_held(self, ctx: StepContext) -> Outcome | None:
        svc = ctx.services
        if not svc.gripper_role:
            return None
        job = svc.jobs.interrupted()
        if job is None:
            return None
        st, fault = self.driver_call(ctx, svc.devices.gripper(svc.gripper_role).status)
        if fault:
            return fault
        if job.release_begun:  # killed between opening over the bin and the booking
            if not st.object_detected:
                svc.jobs.complete_release(job.id, "released over its bin before the restart")
                self.log.warning("release_completed_at_start", job_id=job.id, label=job.label)
                return None
            svc.jobs.abandon_release(job.id)  # the jaws never opened: carry on from here
        if not st.object_detected:
            return None
        ctx.run.job = svc.jobs.activate(job.id, None)
        ctx.run.resuming = True
        self.log.warning("holding_at_start", job_id=job.id, label=job.label,
                         width_mm=round(st.width_m * 1e3, 1))  # fmt: skip
        return Outcome(Event.HOLDING_AT_START)
