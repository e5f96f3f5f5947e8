"""``Approach``: from a safe point above to the pre-grasp pose.

With ``Services.open_while_approaching`` the jaws open to the grasp's width on the way
(the gripper in a thread of its own while the arm moves): the arm arrives with them open
and ``Grasp_Open`` only descends; where the plan runs the move on into the descent
(``JointPath.then``), the arm goes on down once the jaws are open, braking on the
descent's line to wait for them if it must, and ``Grasp_Open`` has nothing left to do.
A failed opening stops the arm; its error is the approach's fault, before the arm's.
The jaws are never left opening behind the state's back (it waits for them).
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.jaws import JawOpening
from states.services import Segment
from states.table import Event

# The jaws the Approach opens must end this near the planned opening (the Fin Ray's
# position resolution is 0.43 mm), or they have met something and are not open.
OPEN_REACH_TOLERANCE_M = 0.004


def _stopping(segments: tuple[Segment, ...]) -> tuple[Segment, ...]:
    """``segments`` with no move running on past its end (``JointPath.then`` dropped)."""
    return tuple(
        replace(s, path=replace(s.path, then=None, then_gate=None)) if s.path.then else s
        for s in segments
    )


def _gated(segments: tuple[Segment, ...], gate: threading.Event) -> tuple[Segment, ...]:
    """``segments`` whose moves run on past their ends only once ``gate`` is set."""
    return tuple(
        replace(s, path=replace(s.path, then_gate=gate)) if s.path.then else s for s in segments
    )


class Approach(State):
    """Run the plan's approach segments (opening the jaws meanwhile, where configured)."""

    path = "Approach"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Move to the object (and on down to it, where the plan runs on into the descent)."""
        plan = ctx.run.plan
        ctx.run.opened_in_approach_m = None
        ctx.run.descended_in_approach = False
        ctx.run.held_width_m = None  # this attempt's grip is verified anew
        if plan is None:
            return self.wait_jaws(ctx) or self.fail(
                FaultCause.COORDINATE_DRIFT, "no plan to approach with"
            )
        spec = plan.grasp
        # The jaws may still be opening after the last release: the arm sets off anyway
        # (the gripper's next command queues behind that opening in its driver), and
        # the state waits for it, and hears its error, once the arm is there.
        if not ctx.services.open_while_approaching or spec is None or not plan.approach:
            # Nothing opens the jaws on the way: the arm stops over the tool for Open.
            fault = self.run_segments(ctx, _stopping(plan.approach))
            return self.wait_jaws(ctx) or fault or Outcome(Event.ARRIVED)
        gripper = ctx.services.devices.gripper(spec.gripper_role)
        arm = ctx.services.devices.arm(plan.approach[-1].role)
        t0 = time.monotonic()
        # A failed opening stops the arm: it never goes on down with the jaws not open.
        opening = JawOpening(
            gripper,
            spec.open_width_m,
            ctx.remaining_s(),
            "open-ahead",
            on_error=arm.stop_now,
            reach_tolerance_m=OPEN_REACH_TOLERANCE_M,
        )
        segments = _gated(plan.approach, opening.opened)
        fault = self.run_segments(ctx, segments)
        arrived_s = time.monotonic() - t0
        released = self.wait_jaws(ctx)
        if not opening.join(ctx.remaining_s()):
            return (
                released
                or fault
                or self.fail(
                    FaultCause.TIMEOUT, "the jaws did not finish opening during the approach"
                )
            )
        # The opening's error first: it is what stopped the arm.
        fault = released or self.opening_fault(ctx, opening) or fault
        if fault:
            return fault
        descended = segments[-1].path.then is not None
        self.log.info(
            "opened_while_approaching",
            width_m=round(spec.open_width_m, 4),
            waited_s=round(max(time.monotonic() - t0 - arrived_s, 0.0), 3),
            descended=descended,
        )
        ctx.run.opened_in_approach_m = spec.open_width_m
        ctx.run.descended_in_approach = descended
        return Outcome(Event.ARRIVED)
