"""The operator's states: ``Paused``, ``EStop``, ``Done``, ``Failed``.

They run no motion; the dispatcher waits in them for operator events (``resume``,
``reset``). ``EStop`` and ``Failed`` return an unfinished active job to pending, so
nothing is lost.
"""

from __future__ import annotations

from states.base import Outcome, State, StepContext
from states.table import Event

WAIT = Outcome(Event.WAIT)


class Paused(State):
    """Held after the current motion segment until ``resume``."""

    path = "Paused"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Announce the pause."""
        self.log.info("cell_paused")
        return WAIT


class EStop(State):
    """Drivers stopped; only ``reset`` leaves this state (to ``SelfCheck``)."""

    path = "EStop"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Stop everything and put the job back."""
        ctx.services.devices.stop_all_now()
        _requeue(ctx, "estop")
        self.log.error("estop_engaged")
        return WAIT


class Done(State):
    """The run is over: scene empty, stop requested or job limit reached."""

    path = "Done"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Announce the end."""
        self.log.info("run_done")
        return WAIT


class Failed(State):
    """The cell cannot go on without an operator (``reset`` retries from ``SelfCheck``)."""

    path = "Failed"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Put the job back and stop."""
        ctx.services.devices.stop_all_now()
        _requeue(ctx, "cell failed")
        self.log.error("cell_failed")
        return WAIT


def _requeue(ctx: StepContext, why: str) -> None:
    job = ctx.services.jobs.active()
    if job is not None:
        ctx.services.jobs.requeue(job.id, why)
    ctx.run.clear_job()
