"""``SelfCheck``: paper 001's S0 — arm state, gripper open-close test, one camera frame.

Entered at start-up, after an emergency-stop reset and after every restart: a restart
never assumes anything about the world.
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
        return Outcome("self_check_passed")
