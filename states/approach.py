"""``Approach``: from a safe point above to the pre-grasp pose.

With ``Services.open_while_approaching`` the jaws open to the grasp's width on the way
(the gripper in a thread of its own while the arm moves): the arm arrives with them open
and ``Grasp_Open`` only descends. Either device's fault ends the approach with the arm's
fault first; the jaws are never left opening behind the state's back (it waits for them).
"""

from __future__ import annotations

import time

from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.jaws import JawOpening
from states.table import Event


class Approach(State):
    """Run the plan's approach segments (opening the jaws meanwhile, where configured)."""

    path = "Approach"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Move to the object."""
        plan = ctx.run.plan
        ctx.run.opened_in_approach_m = None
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
            fault = self.run_segments(ctx, plan.approach)
            return self.wait_jaws(ctx) or fault or Outcome(Event.ARRIVED)
        gripper = ctx.services.devices.gripper(spec.gripper_role)
        t0 = time.monotonic()
        opening = JawOpening(gripper, spec.open_width_m, ctx.remaining_s(), "open-ahead")
        fault = self.run_segments(ctx, plan.approach)
        arrived_s = time.monotonic() - t0
        fault = self.wait_jaws(ctx) or fault
        if not opening.join(ctx.remaining_s()):
            return fault or self.fail(
                FaultCause.TIMEOUT, "the jaws did not finish opening during the approach"
            )
        fault = fault or self.opening_fault(ctx, opening)
        if fault:
            return fault
        self.log.info(
            "opened_while_approaching",
            width_m=round(spec.open_width_m, 4),
            waited_s=round(max(time.monotonic() - t0 - arrived_s, 0.0), 3),
        )
        ctx.run.opened_in_approach_m = spec.open_width_m
        return Outcome(Event.ARRIVED)
