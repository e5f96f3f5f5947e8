"""``Init``: connect every configured device."""

from __future__ import annotations

from states.base import Outcome, State, StepContext
from states.faults import FaultCause
from states.table import Event


class Init(State):
    """Connect the devices; any that cannot be reached is a ``driver_fault``."""

    path = "Init"

    def on_enter(self, ctx: StepContext) -> Outcome:
        """Connect all devices within the state's timeout."""
        checks = ctx.services.devices.connect_all(timeout_s=ctx.remaining_s())
        bad = [c for c in checks if not c.ok]
        for c in checks:
            self.log.info(
                "device_connected" if c.ok else "device_unreachable",
                device=c.device,
                detail=c.detail,
            )
        if bad:
            return self.fail(
                FaultCause.DRIVER_FAULT, "; ".join(f"{c.device}: {c.detail}" for c in bad)
            )
        return Outcome(Event.INITIALISED)
