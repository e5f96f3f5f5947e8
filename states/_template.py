"""How to add a state (copy this file; add the class to ``registry`` and the table).

When is ``on_enter`` called? Right after the machine enters the state, on the dispatcher
thread. What to do there: one step through the services in ``ctx.services`` — a driver
call with ``timeout_s=ctx.remaining_s()``, a perception or planning call — and return
``Outcome(Event.<member>)`` (a ``states.table.Event``: add the member and its row in
``transition_table``) or ``self.fail(FaultCause.X, "what went wrong")``.
What never to do there: sleep, poll in a loop, touch hardware except through a service,
or catch ``BaseException``. Expected problems are fault outcomes; the policy in config
decides what ``Recover`` does with them.
"""

from __future__ import annotations

from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.table import Event


class Example(State):
    """One sentence: what this state achieves."""

    path = "Example"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Do the step and say how it ended."""
        if ctx.run.target is None:
            return self.fail(FaultCause.PERCEPTION_MISS, "nothing to work on")
        return Outcome(Event.ARRIVED)
