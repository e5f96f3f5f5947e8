"""``Approach``: from a safe point above to the pre-grasp pose."""

from __future__ import annotations

from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.table import Event


class Approach(State):
    """Run the plan's approach segments."""

    path = "Approach"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Move to the object."""
        plan = ctx.run.plan
        if plan is None:
            return self.fail(FaultCause.COORDINATE_DRIFT, "no plan to approach with")
        fault = self.run_segments(ctx, plan.approach)
        return fault or Outcome(Event.ARRIVED)
