"""``Grasp``: ``Open → Close → Verify → Lift`` (paper 001's success test: lift, hold, no slip).

The substates live together here because they share the grasp spec and its checks.
"""

from __future__ import annotations

import time
from abc import abstractmethod
from dataclasses import replace
from enum import Enum

from drivers.base import Arm, Gripper, GripperStatus, JointPath, JointTorqueSensing
from states.base import Outcome, State, StepContext
from states.faults import RIDER_SET_DOWN, FaultCause
from states.jaws import hold_lost
from states.services import (
    UNKNOWN_LABEL,
    CellPlan,
    GraspSpec,
    JobInfo,
    LoadChange,
    LoadCheck,
    Segment,
)
from states.table import Event
from states.weigh import LOAD_CONFIRM_S, LOAD_RESIDUAL_MAX_NM, at_rest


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
        return self._weigh(ctx, plan, spec) or Outcome(Event.LIFTED)

    @staticmethod
    def _weighs_as(check: LoadCheck, label: str, expected: float, mass_kg: float) -> str | None:
        """The class a lifted tool labelled ``label`` is by its weight, where that is sure;
        None: its own, or not sure. Lighter than its label, it is the class it weighs as.
        Heavier, something may ride along: a neighbour gripped too or dragged (two pliers
        weigh a hammer: dev scene 32013), or a bolt; only an excess past the release's
        tolerance that no single class weighs (to twice ``redirect_tolerance_kg``) is
        another class."""
        model, tol = check.model, check.redirect_tolerance_kg
        by_weight = model.label_by_mass(mass_kg)
        weight = model.class_mass_kg(by_weight)
        if by_weight == label or weight is None or abs(mass_kg - weight) > tol:
            return None
        excess = mass_kg - expected
        if abs(excess) <= 2.0 * tol:
            return None
        if excess > 0.0:
            rider = model.class_mass_kg(model.label_by_mass(excess))
            if excess <= check.tolerance_for(expected) or (
                rider is not None and abs(excess - rider) <= 2.0 * tol
            ):
                return None
        return by_weight

    @classmethod
    def _verdict(
        cls, check: LoadCheck, label: str, expected: float, mass_kg: float
    ) -> tuple[LiftVerdict, str | None]:
        """What a lift weighing ``mass_kg`` under ``label`` (``expected`` kg) is, and the
        class it weighs as when that is another."""
        if _too_light(check, mass_kg):
            return LiftVerdict.NO_TOOL, None
        by_weight = cls._weighs_as(check, label, expected, mass_kg)
        if by_weight is not None:
            return LiftVerdict.ANOTHER_CLASS, by_weight
        if mass_kg - expected > check.rider_min_kg:
            if cls._two_of(check, expected, mass_kg):
                return LiftVerdict.TWO_OF_ITS_CLASS, None
            return LiftVerdict.RIDER, None
        return LiftVerdict.ITS_OWN, None

    @staticmethod
    def _two_of(check: LoadCheck, expected: float, mass_kg: float) -> bool:
        """Whether ``mass_kg`` is two tools of the class that weighs ``expected`` (within
        twice ``redirect_tolerance_kg``) and no single tool's weight: two wrenches (1.0
        kg) are nothing else, but two pliers weigh a hammer (1.24 against 1.25 kg) and two
        screwdrivers nearly a pliers, and one tool mislabelled must not be taken for two
        (B82 27906: two wrenches lifted together, set down twice, were left on the bed)."""
        tol = 2.0 * check.redirect_tolerance_kg
        one = check.model.class_mass_kg(check.model.label_by_mass(mass_kg))
        return abs(mass_kg - 2.0 * expected) <= tol and (one is None or abs(mass_kg - one) > tol)

    def _weighed(
        self, check: LoadCheck, job: JobInfo, arm: Arm, role: str
    ) -> tuple[tuple[float, ...], LoadChange] | None:
        """The arm's joints at rest and the load it holds against the empty arm
        ``SelfCheck`` learnt, as ``lift_weighed`` logs it; None where the arm cannot
        weigh it or the fit is poor."""
        read = at_rest(arm)
        if isinstance(read, str):
            self.log.warning("lift_not_weighed", reason=read)
            return None
        q, torques = read
        change = check.model.load_held(role, q, torques)
        if change is None:
            return None  # no empty arm learnt, or not for this pose
        expected = check.model.class_mass_kg(job.label)
        self.log.info("lift_weighed", job_id=job.id, label=job.label,
                      mass_kg=round(change.mass_kg, 3),
                      expected_kg=None if expected is None else round(expected, 3),
                      residual_nm=round(change.residual_nm, 3))  # fmt: skip
        return None if change.residual_nm > LOAD_RESIDUAL_MAX_NM else (q, change)

    @staticmethod
    def _verdict_unknown(check: LoadCheck, mass_kg: float) -> tuple[LiftVerdict, str | None]:
        """What an unrecognised object lifted at ``mass_kg`` is: no tool (lighter than
        any), the class it weighs as (within twice ``redirect_tolerance_kg``), or
        something that weighs as no one tool (two together, a tool and a stone)."""
        model = check.model
        if _too_light(check, mass_kg):
            return LiftVerdict.NO_TOOL, None
        by_weight = model.label_by_mass(mass_kg)
        weight = model.class_mass_kg(by_weight)
        if weight is not None and abs(mass_kg - weight) <= 2.0 * check.redirect_tolerance_kg:
            return LiftVerdict.ANOTHER_CLASS, by_weight
        return LiftVerdict.RIDER, None

    def _weigh(self, ctx: StepContext, plan: CellPlan, spec: GraspSpec) -> Outcome | None:
        """Weigh the lifted tool against the empty arm ``SelfCheck`` learnt; one that
        weighs as another class (within ``redirect_tolerance_kg`` of it, and over twice
        that from its label's) is carried to that class's bin, its job relabelled. A
        load lighter than the lightest class by more than the release's tolerance is no
        tool (a stone, a twig, a bolt: B64 scene 23703 booked a pliers' job done on 48
        g): a ``coordinate_drift``, let go where the arm stands and tried again
        elsewhere. A weighing that would act is taken again ``LOAD_CONFIRM_S`` later
        and acted on only when the two agree: under load one reading at "rest" was 0.58
        kg short (a drill weighed a hammer, sent to the hammer bin; CI's sim test). A
        weighing the arm cannot make, or two that disagree, are logged and change
        nothing: the release is weighed again over the bin. Heavier than its label by a
        rider: set back down where it was picked, unless the rider is of its own class
        (``_two_of``): then both go into its bin, carried as slowly as the grip holds the
        two, and the plan says what rides along (``meta["rider_kg"]``) for the release.

        An unrecognised object (``UNKNOWN_LABEL``) is named by its weight alone: within
        twice ``redirect_tolerance_kg`` of a class, its job is that class's and it goes
        to that bin; weighing as no tool, or not weighed at all, or two weighings that
        disagree, it is set back down where it was picked (``coordinate_drift``)."""
        svc, job = ctx.services, ctx.run.job
        check = svc.load_check
        if job is None or not plan.carry:
            return None
        unknown = job.label == UNKNOWN_LABEL
        role = plan.carry[0].role
        arm = svc.devices.arm(role)
        if check is None or not check.weigh_lift or not isinstance(arm, JointTorqueSensing):
            return self._set_down(ctx, plan, spec, job, UNWEIGHED) if unknown else None
        expected = check.model.class_mass_kg(job.label)
        if expected is None and not unknown:
            return None

        def verdict_of(mass_kg: float) -> tuple[LiftVerdict, str | None]:
            if expected is None:
                return self._verdict_unknown(check, mass_kg)
            return self._verdict(check, job.label, expected, mass_kg)

        read = self._weighed(check, job, arm, role)
        if read is None:
            return self._set_down(ctx, plan, spec, job, UNWEIGHED) if unknown else None
        first = read[1].mass_kg
        verdict, by_weight = verdict_of(first)
        if verdict is LiftVerdict.ITS_OWN:
            return None
        time.sleep(LOAD_CONFIRM_S)
        read = self._weighed(check, job, arm, role)
        again = None if read is None else verdict_of(read[1].mass_kg)
        if read is None or again != (verdict, by_weight):
            second = None if read is None else round(read[1].mass_kg, 3)
            self.log.warning("lift_weighing_unsure", job_id=job.id, label=job.label,
                             verdict=verdict.value, first_kg=round(first, 3),
                             second_kg=second)  # fmt: skip
            if unknown:
                why = (f"an unrecognised object weighed {first:.3f} kg, then {second} kg: "
                       f"{UNKNOWN_SET_DOWN}")  # fmt: skip
                return self._set_down(ctx, plan, spec, job, why, first)
            return None
        q, change = read
        mass = change.mass_kg
        if verdict is LiftVerdict.NO_TOOL:
            what = "an unrecognised object" if expected is None else f"a {job.label}"
            weight = "no tool" if expected is None else f"{expected:.2f} kg"
            return self.fail(
                FaultCause.COORDINATE_DRIFT,
                f"the jaws lifted {mass:.3f} kg: no tool weighs so little ({what}: {weight})",
            )
        if verdict is LiftVerdict.TWO_OF_ITS_CLASS:
            assert expected is not None
            carry = check.model.recarry(job.label, role, q, spec.force_n, plan.centre_tcp_m, mass)
            if carry:
                # Both go into its bin: carried as slowly as the grip holds the two, and the
                # release, weighing both, books the rider (``Perceive``: of its class, gone
                # from the bed, in that bin: done).
                meta = {**plan.meta, "rider_kg": round(mass - expected, 3)}
                ctx.run.plan = replace(plan, carry=carry, meta=meta)
                self.log.warning("rider_of_its_class_carried", job_id=job.id, label=job.label,
                                 mass_kg=round(mass, 3), rider_kg=meta["rider_kg"])  # fmt: skip
                return None
            verdict = LiftVerdict.RIDER  # no carry times for the two: set down as a rider
        if verdict is LiftVerdict.RIDER:
            if expected is None:
                why = f"the jaws lifted {mass:.3f} kg, no one tool's weight: {UNKNOWN_SET_DOWN}"
            else:
                why = (f"the jaws lifted {mass:.3f} kg, {mass - expected:.3f} kg more than a "
                       f"{job.label} ({expected:.2f} kg) and no other tool's "
                       f"weight: {RIDER_SET_DOWN} where it was picked")  # fmt: skip
            return self._set_down(ctx, plan, spec, job, why, mass)
        assert by_weight is not None
        weight_kg = check.model.class_mass_kg(by_weight) or 0.0
        planned = str(plan.meta.get("planned_as", job.label))
        carry = plan.carry
        if by_weight != planned:
            carry = check.model.recarry(by_weight, role, q, spec.force_n, plan.centre_tcp_m)
        if not carry:
            self.log.warning("carry_not_redirected", job_id=job.id, label=job.label,
                             weighs_as=by_weight, reason="no carry into its bin")  # fmt: skip
            if unknown:
                why = f"weighed as a {by_weight}, and no carry reaches its bin: {UNKNOWN_SET_DOWN}"
                return self._set_down(ctx, plan, spec, job, why, mass)
            return None
        was = "an unrecognised object" if expected is None else (
            f"not a {job.label} ({expected:.2f} kg)"
        )  # fmt: skip
        note = f"lifted, it weighed {mass:.3f} kg: a {by_weight} ({weight_kg:.2f} kg), {was}"
        ctx.run.job = svc.jobs.relabel(job.id, by_weight, note)
        ctx.run.plan = replace(plan, carry=carry, meta={**plan.meta, "relabelled_from": job.label})
        self.log.warning("carry_redirected", job_id=job.id, label=job.label, to=by_weight,
                         mass_kg=round(mass, 3))  # fmt: skip
        return None

    def _set_down(
        self,
        ctx: StepContext,
        plan: CellPlan,
        spec: GraspSpec,
        job: JobInfo,
        why: str,
        mass_kg: float | None = None,
    ) -> Outcome:
        """A lifted tool heavier than its label by over ``rider_min_kg`` that weighs as no
        other class has something riding on it: a neighbour gripped too or hooked on. In
        the carry the rider falls where it will: off the bed, into another tool's bin
        with no job, or it pulls the grip past its limit (B62 23105: a pliers lifted at
        3.11 kg under a hammer label; the hammer on it fell into the pliers bin). It is
        set back down the way it was lifted, to the grasp pose (a rider that meets the
        bed first stops the arm above it: that is down), let go and lifted clear; the
        ``coordinate_drift`` (``why``) then tries the job again, elsewhere on the tool
        first. An unrecognised object the weighing cannot name is set down the same way."""
        grasp_q = _grasp_pose(plan)
        if grasp_q is None or not plan.lift:
            return self.fail(FaultCause.COORDINATE_DRIFT, why + " (no way down: let go here)")
        lift = plan.lift[-1]
        up = [w for seg in plan.lift for w in seg.path.waypoints_rad]
        down = JointPath(
            (*reversed(up[:-1]), grasp_q),
            lift.path.max_speed_scale * SET_DOWN_SCALE,
            f"set_down:{job.id}",
            lift.path.max_accel_scale * SET_DOWN_SCALE**2,
        )
        self.log.warning("lift_set_down", job_id=job.id, label=job.label,
                         mass_kg=None if mass_kg is None else round(mass_kg, 3))  # fmt: skip
        fault = self.run_segments(ctx, (Segment(lift.role, down),))
        if fault is not None and not _stopped_on_the_way(fault):
            return fault
        fault = self.open_to_let_go(ctx, spec.gripper_role)
        if fault:
            return fault
        clear = JointPath(tuple(up), lift.path.max_speed_scale, f"set_down_clear:{job.id}",
                          lift.path.max_accel_scale)  # fmt: skip
        fault = self.run_segments(ctx, (Segment(lift.role, clear),))
        if fault is not None and not _stopped_on_the_way(fault):
            return fault
        return self.fail(FaultCause.COORDINATE_DRIFT, why)


class LiftVerdict(Enum):
    """What ``Grasp_Lift``'s weighing makes of the load in the jaws."""

    ITS_OWN = "its_own"  # its label's weight, or not sure: carried as planned
    NO_TOOL = "no_tool"  # lighter than any tool: a stone, a twig
    RIDER = "rider"  # heavier by a rider: set back down
    TWO_OF_ITS_CLASS = "two_of_its_class"  # and a rider of its own class: both to its bin
    ANOTHER_CLASS = "another_class"  # another class's weight: carried to its bin


# Why an unrecognised object's lift was set back down.
UNKNOWN_SET_DOWN = "its weight names no tool; set back down where it was picked"
UNWEIGHED = f"an unrecognised object the arm cannot weigh: {UNKNOWN_SET_DOWN}"

# The set-down runs at this share of the lift's speed (its accelerations at its square):
# the load is heavier than the lift was timed for.
SET_DOWN_SCALE = 0.5


def _too_light(check: LoadCheck, mass_kg: float) -> bool:
    """Lighter than the lightest class by more than the release's tolerance: no tool."""
    lightest = check.model.class_mass_kg(check.model.label_by_mass(0.0))
    return lightest is not None and mass_kg < lightest - check.tolerance_for(lightest)


def _grasp_pose(plan: CellPlan) -> tuple[float, ...] | None:
    """The joints the jaws closed at: the descent's end (``CellPlan.descend``, or the
    line an approach runs on into)."""
    if plan.descend:
        return tuple(plan.descend[-1].path.waypoints_rad[-1])
    for seg in reversed(plan.approach):
        if seg.path.then is not None and len(seg.path.then.waypoints_rad):
            return tuple(seg.path.then.waypoints_rad[-1])
    return None


def _stopped_on_the_way(fault: Outcome) -> bool:
    """A move that settled short (it met the bed, the heap or the rider): the arm stands
    where it stopped, and the set-down goes on from there."""
    return fault.fault is not None and fault.fault.cause is FaultCause.DRIVER_FAULT
