"""``Work``: the cell's own step.

- tools: ``Transfer`` (``Carry → Release``): carry to the class's bin and drop it.
- logs: ``Mill`` (``Present → Cut → Retract`` per design joint), then ``Transfer``
  to the outfeed.
"""

from __future__ import annotations

import contextvars
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from common.errors import DriverError
from drivers.base import Arm, Gripper, GripperStatus, JointPath, JointTorqueSensing, as_q_tuple
from states.base import Outcome, State, StepContext, UnnamedLoad
from states.faults import RELEASED_AS_ANOTHER, Fault, FaultCause
from states.jaws import JawOpening, hold_lost, let_go_width_m
from states.lookahead import Lookahead
from states.services import CellPlan, JobInfo, JobStatus, LoadCheck, MillStep, Segment
from states.table import Event
from states.weigh import (
    LOAD_CONFIRM_S,
    LOAD_FALL_S,
    LOAD_RESIDUAL_MAX_NM,
    LOAD_SAME_POSE_RAD,
    at_rest,
)

WATCH_JOIN_S = 2.0  # longest wait for a grip read in flight when the move has ended
# A loss found, the joints are read again this much later for their speeds: the tool flies
# on with the TCP (20 ms more travel before a stop, at 1 m/s 2 cm).
SPEED_SAMPLE_S = 0.02


@dataclass(frozen=True)
class GripLoss:
    """The first read of a watched move that found the jaws empty."""

    q_rad: tuple[float, ...]  # the arm's measured joints just after that read
    after_s: float  # since the watch began
    over_drop: bool  # the object falls into its drop point from there


class GripWatch:
    """Reads ``gripper`` every ``period_s`` while a blocking move runs (a context manager
    around it): ``loss`` is the first read that found the object gone (``hold_lost``: no
    contact, or the jaws closed well past ``held_width_m``), with the arm's joints read
    just after it. Where ``over_drop(q, qd)`` (the joints and their speeds, from a
    second read ``SPEED_SAMPLE_S`` later) says the object falls into its drop point,
    the move goes on; anywhere else the arm is stopped at once (``stop_now``): whatever
    the jaws may still be dragging is not carried on to a bin. A read that fails is
    passed over (the check at the end of the move reports the device). ``period_s`` <= 0
    watches nothing. With ``on_over_drop``, the joints are read at every period as well,
    and it is called once, from the watch's thread, the first time the arm holding its
    object is over the drop point (``over_drop(q, None)``)."""

    def __init__(
        self,
        gripper: Gripper,
        arm: Arm | None,
        period_s: float,
        over_drop: Callable[[tuple[float, ...], tuple[float, ...] | None], bool] = (
            lambda q, qd: False
        ),
        on_over_drop: Callable[[], None] | None = None,
        held_width_m: float | None = None,
    ) -> None:
        self._gripper, self._arm, self._period_s = gripper, arm, period_s
        self._held_width_m = held_width_m
        self._over_drop = over_drop
        self._on_over_drop = on_over_drop
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self.loss: GripLoss | None = None

    def __enter__(self) -> GripWatch:
        if self._period_s > 0.0 and self._arm is not None:
            ctx = contextvars.copy_context()  # the dispatcher's log context
            self._thread = threading.Thread(
                target=ctx.run, args=(self._watch,), name="grip-watch", daemon=True
            )
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join(WATCH_JOIN_S)

    def _watch(self) -> None:
        start = time.monotonic()
        arm = self._arm
        assert arm is not None
        while not self._done.wait(self._period_s):
            try:
                if not hold_lost(self._gripper.status(), self._held_width_m):
                    self._arrived(arm)
                    continue
                t0, q = time.monotonic(), as_q_tuple(arm.joint_positions_rad())
            except DriverError:
                continue
            qd = self._joint_speeds(arm, q, t0)
            over = bool(self._over_drop(q, qd))
            if not over:
                arm.stop_now()
            self.loss = GripLoss(q, time.monotonic() - start, over)
            return

    def _arrived(self, arm: Arm) -> None:
        """Call ``on_over_drop`` (once) when the arm is over the drop point."""
        if self._on_over_drop is None:
            return
        if self._over_drop(as_q_tuple(arm.joint_positions_rad()), None):
            call, self._on_over_drop = self._on_over_drop, None
            call()

    @staticmethod
    def _joint_speeds(arm: Arm, q: tuple[float, ...], t0: float) -> tuple[float, ...] | None:
        """The joints' speeds from a second read ``SPEED_SAMPLE_S`` after ``q`` (a tool
        lost while the arm moves flies on with it); None when that read fails."""
        time.sleep(SPEED_SAMPLE_S)
        try:
            t1, q1 = time.monotonic(), as_q_tuple(arm.joint_positions_rad())
        except DriverError:
            return None
        if t1 - t0 <= 0.0 or len(q1) != len(q):
            return None
        return tuple((b - a) / (t1 - t0) for a, b in zip(q, q1, strict=True))


def _holding(state: State, ctx: StepContext, plan: CellPlan) -> Outcome | None:
    """``slip`` unless the gripper still holds the object (``hold_lost``)."""
    if plan.grasp is None:
        return state.fail(FaultCause.COORDINATE_DRIFT, "no grasp in the plan")
    g = ctx.services.devices.gripper(plan.grasp.gripper_role)
    st, fault = state.driver_call(ctx, g.status)
    if fault:
        return fault
    lost = hold_lost(st, ctx.run.held_width_m)
    if lost:
        return state.fail(FaultCause.SLIP, f"object lost in transfer: {lost}")
    return None


class TransferCarry(State):
    """Carry the held object to its drop point, watching the grip on the way.

    With ``Services.grip_watch_period_s`` set, the gripper is read while the arm moves.
    An object that left the jaws where it falls into its own drop point (the planner's
    ``drops_into``: a tool over its bin) is delivered: its release is begun in the job
    book at once (a restart then books it done) and ``Release`` books it. Lost anywhere
    else, the arm is stopped where it is (a tool still wedged in the fingers is not
    carried on into a bin behind the job book's back) and it is a ``slip``, as is an
    object missing at the end of an unwatched carry: a slip is never booked done.
    """

    path = "Work_Transfer_Carry"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Carry."""
        plan = ctx.run.plan
        if plan is None:
            return self.fail(FaultCause.COORDINATE_DRIFT, "no plan to carry with")
        if plan.grasp is None or not plan.carry:
            return self.fault_or_holding(ctx, plan, self.run_segments(ctx, plan.carry))
        svc = ctx.services
        role = plan.carry[0].role
        gripper = svc.devices.gripper(plan.grasp.gripper_role)
        arm = svc.devices.arm(role) if svc.grip_watch_period_s > 0.0 else None
        job = ctx.run.job
        label = job.label if job is not None else ""

        centre, ends = plan.centre_tcp_m, plan.ends_tcp_m

        def over_drop(q: tuple[float, ...], qd: tuple[float, ...] | None) -> bool:
            return job is not None and svc.planner.drops_into(label, role, q, qd, centre, ends)

        ahead = svc.perceive_while_carrying
        if ahead and ctx.run.lookahead is not None:
            # An earlier look (a Perceive has waited for it since: it has ended) is never
            # this release's: one look at a time, and only the one begun below is marked.
            ctx.run.lookahead.wait(ctx.remaining_s())
            ctx.run.lookahead = None
        begun: list[Lookahead] = []

        def look_ahead() -> None:  # the watch's thread, once the arm is over the bin
            begun.append(self.new_lookahead(ctx))

        on_over = look_ahead if ahead and job is not None else None
        watch = GripWatch(gripper, arm, svc.grip_watch_period_s, over_drop, on_over,
                          ctx.run.held_width_m)  # fmt: skip
        with watch:
            # Over the bin, out of the camera's view of the bed, the next look begins (from
            # the watch, while the arm still comes down to its stop there; else after the
            # carry's first segment, while the rest of it and the jaws opening go on).
            fault = self.run_segments(ctx, plan.carry[:1])
            if ahead and not begun and fault is None and watch.loss is None:
                begun.append(self.new_lookahead(ctx))
            if fault is None and watch.loss is None:
                fault = self.run_segments(ctx, plan.carry[1:])
        if begun:
            ctx.run.lookahead = begun[0]
        loss = watch.loss
        if loss is None:
            return self.fault_or_holding(ctx, plan, fault)
        if job is not None and loss.over_drop:
            svc.jobs.begin_release(job.id)
            ctx.run.job = replace(job, release_begun=True)
            self.log.warning("dropped_over_bin", job_id=job.id, label=job.label,
                             after_s=round(loss.after_s, 3))  # fmt: skip
            return fault or Outcome(Event.CARRIED)
        return self.fail(  # the watch stopped the arm there (the stop is not the fault)
            FaultCause.SLIP,
            f"object lost in transfer {loss.after_s:.2f} s into the carry, not over its bin: "
            "the carry stopped there",
        )

    def new_lookahead(self, ctx: StepContext) -> Lookahead:
        """The next ``Perceive``'s look, begun in the background."""
        ahead = Lookahead(ctx.services.perception, ctx.cell, ctx.services.perceive_timeout_s)
        self.log.info("lookahead_started")
        return ahead

    def fault_or_holding(self, ctx: StepContext, plan: CellPlan, fault: Outcome | None) -> Outcome:
        """The carry's fault, else ``slip`` unless the gripper still holds, else carried."""
        return fault or _holding(self, ctx, plan) or Outcome(Event.CARRIED)


# A tool cell's jaws have let their tool go once they stand this far past the width they
# held it at and feel nothing: the rest of the opening (at the Fin Ray's 50 mm/s, ~1 s
# more) goes on while the cell looks for the next tool, and the next Approach waits for it.
RELEASE_LET_GO_M = 0.008
RELEASE_POLL_S = 0.01


@dataclass(frozen=True)
class _OtherClass:
    """A release that weighed as a tool of another class, and not as its job's."""

    label: str  # the class it weighs as
    mass_kg: float


@dataclass(frozen=True)
class _Weighing:
    """The arm over the bin with its load, before the jaws open."""

    role: str
    arm: Arm
    q_rad: tuple[float, ...]
    torques_nm: tuple[float, ...]


class TransferRelease(State):
    """Open over the drop point; the job is done once its tool has left the jaws.

    The release is one intent in the job book: it is committed before the jaws open and
    cleared by the booking, so a restart in between asks the gripper (``SelfCheck``) and
    a fault in between asks it in ``Recover``; a tool is never booked twice or not at all.
    A tool that left the jaws on the way was already a ``slip`` at the end of the carry
    (``TransferCarry``), never a done job.
    """

    path = "Work_Transfer_Release"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Release and close the job."""
        plan, job = ctx.run.plan, ctx.run.job
        if plan is None or plan.grasp is None or job is None:
            return self.fail(FaultCause.COORDINATE_DRIFT, "nothing to release")
        g = ctx.services.devices.gripper(plan.grasp.gripper_role)
        # Weighed only with the tool still in the jaws (not one that fell into its bin).
        weighing = None if job.release_begun else self._weigh_before(ctx, plan)
        if weighing is not None:
            moved = self._carry_on_if_another(ctx, plan, job, weighing)
            if isinstance(moved, Outcome):
                return moved
            if moved is not None:
                plan, job = ctx.run.plan, ctx.run.job
                assert plan is not None
                assert job is not None
                weighing = self._weigh_before(ctx, plan)
        assert plan.grasp is not None
        if not job.release_begun:  # begun already when the tool fell into its bin
            ctx.services.jobs.begin_release(job.id)
            ctx.run.job = job = replace(job, release_begun=True)
        held, fault = self.driver_call(ctx, g.status)
        if fault:
            return fault
        # The planned opening, and always past what the jaws hold now: a tool gripped where
        # it is wider than it was measured stays in jaws opened only to the plan's width.
        width_m = let_go_width_m(plan.release_width_m, held.width_m, plan.grasp.release_clearance_m)
        if ctx.cell == "tools":
            st, fault = self._let_go(ctx, g, held.width_m, width_m)
        else:
            _, fault = self.driver_call(ctx, lambda: g.open(width_m, ctx.remaining_s()))
            st, fault = (None, fault) if fault else self.driver_call(ctx, g.status)
        if fault or st is None:
            return fault or self.fail(FaultCause.DRIVER_FAULT, "no gripper status after opening")
        if st.object_detected:
            return self.fail(
                FaultCause.DRIVER_FAULT,
                f"the gripper still reports its object after opening to {width_m * 1e3:.0f} mm",
            )
        start = ctx.run.cycle_start_mono_s
        cycle_s = time.monotonic() - start if start is not None else None
        check = ctx.services.load_check
        other = (
            None
            if weighing is None or check is None
            else self._weigh_after(ctx, check, weighing, job)
        )
        if other is not None:
            return self._requeue_weighed_as_another(ctx, job, other)
        ctx.services.jobs.finish(job.id, JobStatus.DONE, cycle_s, plan.grasp_label, "")
        if ctx.run.lookahead is not None:  # begun over this bin: the next Perceive's look
            ctx.run.lookahead.valid = True
        self.log.info(
            "job_done",
            job_id=job.id,
            label=job.label,
            cycle_time_s=round(cycle_s, 3) if cycle_s is not None else None,
            milling_error_mm={k: round(v * 1e3, 3) for k, v in ctx.run.milling_errors_m.items()},
        )
        ctx.run.clear_job()
        return Outcome(Event.RELEASED)

    def _requeue_weighed_as_another(
        self, ctx: StepContext, job: JobInfo, other: _OtherClass
    ) -> Outcome:
        """What the jaws let go of weighs as a tool of another class, not as the job's
        (B68gt scene 24708: a hammer's grasp lifted a wrench hanging off it, the hammer
        stayed behind, and the wrench went into the hammer bin while the hammer's job was
        booked done). The job goes back to pending and the next look decides: its tool
        still on the bed is picked again, and what went in is booked as the tools gone
        with this pick or as an object no look named; its tool gone, it was what went in
        (a class flip), and the job is done."""
        note = (
            f"{RELEASED_AS_ANOTHER} into the {job.label} bin: {other.mass_kg:.2f} kg, "
            f"a {other.label} by its weight"
        )
        ctx.services.jobs.requeue(job.id, Fault(FaultCause.COORDINATE_DRIFT, self.path, note))
        self.log.warning("job_requeued_weighed_as_another", job_id=job.id, label=job.label,
                         by_weight=other.label, mass_kg=round(other.mass_kg, 3))  # fmt: skip
        ctx.run.clear_job()
        return Outcome(Event.RELEASED)

    def _carry_on_if_another(
        self, ctx: StepContext, plan: CellPlan, job: JobInfo, before: _Weighing
    ) -> Outcome | str | None:
        """Over the bin, before the jaws open, what they hold is weighed against the
        empty arm ``SelfCheck`` learnt, twice: within twice ``redirect_tolerance_kg`` of
        another class and further than that from the job's, both times, it is that
        class's tool, and it is carried on to that bin (back up the release's way down,
        then a carry from there), its job relabelled. Here, the carry's shaking over and
        the arm at rest, a rider has fallen off, and the weighing (settled, each tool
        within 0.03 kg of its class) tells a pliers (0.62 kg) from a wrench (0.50) that
        the lift's weighing, wary of a bolt riding on the wrench, left alone (B76 scene
        26509: a pliers seen as a wrench lifted at 0.615 kg and went into the wrench
        bin). B75 scene 26305: a wrench lifted with something hanging off it weighed a
        hammer at the lift and went to the hammer bin; the rider fell off in the carry,
        and over the bin the jaws held 0.51 kg. Returns the new bin's label, a fault of
        the moves, or None (nothing to do, or no way there)."""
        check = ctx.services.load_check
        if (check is None or not check.redirect_over_bin or ctx.cell != "tools"
                or not plan.carry or plan.grasp is None
                or plan.rider_kg):  # two of its class: not one of another  # fmt: skip
            return None
        model = check.model
        expected = model.class_mass_kg(job.label)
        if expected is None:
            return None

        def weighs_as(torques_nm: tuple[float, ...]) -> tuple[str, float] | None:
            change = model.load_held(before.role, before.q_rad, torques_nm)
            if change is None or change.residual_nm > LOAD_RESIDUAL_MAX_NM:
                return None
            mass = change.mass_kg
            by_weight = model.label_by_mass(mass)
            weight = model.class_mass_kg(by_weight)
            near = 2.0 * check.redirect_tolerance_kg
            if (by_weight == job.label or weight is None or abs(mass - weight) > near
                    or abs(mass - expected) <= near):  # fmt: skip
                return None
            return by_weight, mass

        first = weighs_as(before.torques_nm)
        if first is None:
            return None
        time.sleep(LOAD_CONFIRM_S)  # acted on only when a second reading agrees
        read = self._at_rest(before.arm)
        second = None if read is None else weighs_as(read[1])
        if second is None or second[0] != first[0]:
            self.log.warning("release_weighing_unsure", job_id=job.id, label=job.label,
                             first_kg=round(first[1], 3),
                             second_kg=None if second is None else round(second[1], 3))  # fmt: skip
            return None
        by_weight, mass_kg = second
        weight = model.class_mass_kg(by_weight) or 0.0
        # A carry that ends with a line down into the bin goes back up it first; one that
        # lets go where it ends (``release_height_m`` at the carry's height, the shipped
        # config) carries on from where the arm stands.
        back: tuple[Segment, ...] = ()
        over_q = before.q_rad
        if len(plan.carry) >= 2:
            down, over = plan.carry[-1], plan.carry[-2]
            over_q = tuple(over.path.waypoints_rad[-1])
            up = JointPath((*reversed(down.path.waypoints_rad[:-1]), over_q),
                           down.path.max_speed_scale, f"back_up:{job.id}",
                           down.path.max_accel_scale)  # fmt: skip
            back = (Segment(down.role, up),)
        carry = model.recarry(by_weight, before.role, over_q, plan.grasp.force_n, plan.centre_tcp_m)
        if not carry:
            self.log.warning("release_not_redirected", job_id=job.id, label=job.label,
                             weighs_as=by_weight, reason="no carry into its bin")  # fmt: skip
            return None
        self.log.warning("release_redirected", job_id=job.id, label=job.label, to=by_weight,
                         mass_kg=round(mass_kg, 3))  # fmt: skip
        fault = self.run_segments(ctx, (*back, *carry))
        if fault is not None:
            return fault
        note = (f"over the {job.label} bin it weighed {mass_kg:.3f} kg: a {by_weight} "
                f"({weight:.2f} kg), carried on to its bin")  # fmt: skip
        ctx.run.job = ctx.services.jobs.relabel(job.id, by_weight, note)
        ctx.run.plan = replace(plan, carry=carry)
        return by_weight

    def _weigh_before(self, ctx: StepContext, plan: CellPlan) -> _Weighing | None:
        """The arm's joints and torques at rest over the bin, its tool in the jaws; None
        when releases are not weighed, the arm cannot be, or a read fails (the weighing
        is a check of the book, never a reason to stop the release)."""
        svc = ctx.services
        if svc.load_check is None or ctx.cell != "tools":
            return None
        role = plan.carry[-1].role if plan.carry else (svc.arm_roles[0] if svc.arm_roles else "")
        arm = svc.devices.arm(role)
        if not isinstance(arm, JointTorqueSensing):
            return None
        read = self._at_rest(arm)
        return None if read is None else _Weighing(role, arm, *read)

    def _at_rest(self, arm: Arm) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """The arm's joints and its torques once at rest; None (logged) when a read fails
        or it does not come to rest."""
        read = at_rest(arm)
        if isinstance(read, str):
            self.log.warning("release_not_weighed", reason=read)
            return None
        return read

    def _weigh_after(
        self, ctx: StepContext, check: LoadCheck, before: _Weighing, job: JobInfo
    ) -> _OtherClass | None:
        """Weigh what the jaws let go of. More than the tool's class is left for the next
        look to book (``RunState.unnamed_load``); the weight of another class and not of
        the job's is returned (the job's tool may not be what went in), and left for the
        next look too, as a load with nothing of the job's own in it."""
        time.sleep(LOAD_FALL_S)
        read = self._at_rest(before.arm)
        if read is None:
            return None
        q, after = read
        moved = max((abs(a - b) for a, b in zip(q, before.q_rad, strict=True)), default=0.0)
        if moved > LOAD_SAME_POSE_RAD:
            self.log.warning("release_not_weighed", reason=f"the arm moved {moved:.4f} rad")
            return None
        change = check.model.load_left(before.role, before.q_rad, before.torques_nm, after)
        expected = check.model.class_mass_kg(job.label)
        self.log.info("release_weighed", job_id=job.id, label=job.label,
                      mass_kg=round(change.mass_kg, 3),
                      expected_kg=None if expected is None else round(expected, 3),
                      residual_nm=round(change.residual_nm, 3))  # fmt: skip
        if expected is None or change.residual_nm > LOAD_RESIDUAL_MAX_NM:
            return None
        # A rider of its class the lift weighed (``Grasp_Lift``) is expected in as well:
        # two wrenches weigh as a hammer within the release's tolerance, and are not one.
        rider = ctx.run.plan.rider_kg if ctx.run.plan is not None else 0.0
        by_weight = check.model.label_by_mass(change.mass_kg)
        weight = check.model.class_mass_kg(by_weight)
        other = None
        if (by_weight != job.label and weight is not None
                and abs(change.mass_kg - expected - rider) > check.tolerance_for(expected + rider)
                and abs(change.mass_kg - weight) <= check.tolerance_for(weight)):  # fmt: skip
            # In a bin already (B57: a pliers and a wrench released as hammers weighed
            # 0.60, 0.49 kg): the book must say what went in, and the job's tool may lie
            # on the bed still.
            self.log.warning("release_weighed_as_another", job_id=job.id, label=job.label,
                             by_weight=by_weight, mass_kg=round(change.mass_kg, 3))  # fmt: skip
            other = _OtherClass(by_weight, change.mass_kg)
        tolerance = check.tolerance_for(expected)  # past this, more than its own tool went in
        if other is not None or change.mass_kg - expected > tolerance:
            target = ctx.run.target
            near = tuple(float(v) for v in target.p_base_m) if target is not None else (0.0,) * 3
            ctx.run.unnamed_load = UnnamedLoad(
                pick_key=ctx.run.last_picked_key or "",
                job_id=job.id,
                bin_label=job.label,
                weighed_kg=change.mass_kg,
                expected_kg=0.0 if other is not None else expected,
                near_p_base_m=(near[0], near[1], near[2]),
                job_requeued=other is not None,
            )
        if other is None and change.mass_kg - expected > tolerance:
            self.log.warning(
                "release_weighed_more",
                job_id=job.id,
                label=job.label,
                mass_kg=round(change.mass_kg, 3),
                expected_kg=round(expected, 3),
            )
        return other

    def _let_go(
        self, ctx: StepContext, g: Gripper, held_m: float, width_m: float
    ) -> tuple[GripperStatus | None, Outcome | None]:
        """Open toward ``width_m`` in the background and return the gripper's status as
        soon as the jaws have let go (``RELEASE_LET_GO_M`` past ``held_m``, nothing
        felt), or once the opening ended; the opening is left in ``RunState``."""
        fault = self.wait_jaws(ctx)
        if fault:
            return None, fault
        opening = JawOpening(g, width_m, ctx.remaining_s(), "release-open")
        while True:
            ended = opening.done
            st, fault = self.driver_call(ctx, g.status)
            if fault:
                opening.join(ctx.remaining_s())
                return None, fault
            if ended or (not st.object_detected and st.width_m >= held_m + RELEASE_LET_GO_M):
                break
            if time.monotonic() >= ctx.deadline_mono_s:  # it opens on: the next opener waits
                ctx.run.jaws_opening = opening
                felt = "feel the tool" if st.object_detected else "feel nothing"
                return None, self.fail(
                    FaultCause.TIMEOUT,
                    f"the jaws had not let the tool go when the step's time ran out: at "
                    f"{st.width_m * 1e3:.0f} mm of the {held_m * 1e3:.0f} mm they held, "
                    f"they {felt}",
                )
            time.sleep(RELEASE_POLL_S)
        fault = self.opening_fault(ctx, opening) if ended else None
        if fault:
            return None, fault
        if not ended:
            ctx.run.jaws_opening = opening
        # The release's moment (``bench.timing``: the end of paper 001's task time).
        self.log.info("tool_let_go", width_m=round(float(st.width_m), 4),
                      jaws_still_opening=not ended)  # fmt: skip
        return st, None


def _step(ctx: StepContext) -> MillStep | None:
    plan = ctx.run.plan
    if plan is None or ctx.run.joint_index >= len(plan.mill):
        return None
    return plan.mill[ctx.run.joint_index]


class MillPresent(State):
    """The handling robot presents the log's next joint to the spindle."""

    path = "Work_Mill_Present"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Present (on to the transfer when the job book has every joint cut already)."""
        plan = ctx.run.plan
        if plan is not None and not plan.mill:
            self.log.info("joints_all_cut", job_id=ctx.run.job.id if ctx.run.job else None)
            return Outcome(Event.JOINTS_DONE)
        step = _step(ctx)
        if step is None or ctx.run.plan is None:
            return self.fail(FaultCause.IK_UNREACHABLE, "no milling step to present")
        fault = self.run_segments(ctx, step.present) or _holding(self, ctx, ctx.run.plan)
        return fault or Outcome(Event.PRESENTED)


class MillCut(State):
    """Spindle on, the milling robot cuts the pocket, spindle off; check the fit."""

    path = "Work_Mill_Cut"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Cut one half-lap joint."""
        step = _step(ctx)
        if step is None:
            return self.fail(FaultCause.IK_UNREACHABLE, "no milling step to cut")
        out = ctx.services.devices.outputs()
        if out is not None:
            _, fault = self.driver_call(ctx, lambda: out.set_output(step.spindle_output, True))
            if fault:
                return fault
        try:
            fault = self.run_segments(ctx, step.cut)
        finally:
            if out is not None:
                self.driver_call(ctx, lambda: out.set_output(step.spindle_output, False))
        if fault:
            return fault
        milling = ctx.services.milling
        err_m: float | None = None
        if milling is not None:
            err_m = milling.joint_error_m(step.joint_id)
            ctx.run.milling_errors_m[step.joint_id] = err_m
            self.log.info("joint_milled", joint=step.joint_id, error_mm=round(err_m * 1e3, 3))
            if err_m > step.tolerance_m:
                return self.fail(
                    FaultCause.SLIP,
                    f"joint {step.joint_id} off by {err_m * 1e3:.2f} mm "
                    f"(tolerance {step.tolerance_m * 1e3:.2f} mm): the log moved in the clamp",
                )
        job = ctx.run.job
        if job is not None:  # booked as it is finished: a restart goes on with the next
            ctx.services.jobs.book_pocket(job.id, step.joint_id, err_m)
        return Outcome(Event.CUT)


class MillRetract(State):
    """The milling robot backs off; next joint or on to transfer."""

    path = "Work_Mill_Retract"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Retract."""
        step = _step(ctx)
        plan = ctx.run.plan
        if step is None or plan is None:
            return self.fail(FaultCause.IK_UNREACHABLE, "no milling step to retract from")
        fault = self.run_segments(ctx, step.retract)
        if fault:
            return fault
        ctx.run.joint_index += 1
        return Outcome(
            Event.NEXT_JOINT if ctx.run.joint_index < len(plan.mill) else Event.JOINTS_DONE
        )
