"""The machine's ``estop`` halts the arms with a latch that only its ``reset`` lifts."""

from __future__ import annotations

from typing import Any

import pytest
from cellharness import run_fake_cell

from controller.machine import PRIORITY_ESTOP, CellMachine
from drivers.base import HALT_LATCHED_DETAIL, JointPath, MotionOutcome, MotionResult
from states.faults import Fault


def _probe_moves(machine: CellMachine) -> list[MotionResult]:
    """One move on every arm of the cell, as a state would make it."""
    devices = machine.services.devices
    path = JointPath(((0.0,) * 6,), 1.0, "probe")
    return [devices.arm(role).move_path(path, timeout_s=1.0) for role in machine.services.arm_roles]


@pytest.mark.parametrize("cell", ["tools", "logs"])
def test_estop_latches_a_halt_that_a_reset_lifts_once_no_estop_is_queued(cell: str) -> None:
    """After an estop every arm refuses to move until reset; a reset handled while another
    estop is still queued keeps the latch and the machine in EStop, the next reset lifts
    it, and the job put back by the estop is then done."""
    seen: dict[str, Any] = {}

    def hook(machine: CellMachine, path: str) -> Fault | None:
        if path == "Approach" and "estop" not in seen:
            seen["estop"] = machine.request("estop")
        elif path == "EStop" and "in_estop" not in seen:
            seen["in_estop"] = _probe_moves(machine)
            # A reset taken from the queue while an operator's second estop waits in it.
            machine.post("reset", priority=PRIORITY_ESTOP - 1)
            machine.post("estop", priority=PRIORITY_ESTOP)
            assert machine.request("reset")["ok"]
        return None

    run = run_fake_cell(cell=cell, n_objects=1, hook=hook)
    assert seen["estop"] == {"ok": True, "detail": "arms halted; entering EStop"}
    assert seen["in_estop"]
    for result in seen["in_estop"]:
        assert result.outcome is MotionOutcome.STOPPED
        assert result.detail == HALT_LATCHED_DETAIL
    fired = run.machine.fired
    assert sum(n for (_, t, d), n in fired.items() if t == "estop" and d == "EStop") == 1
    assert fired[("EStop", "reset", "SelfCheck")] == 1  # the first reset was refused
    assert run.summary.final_state == "Done"
    assert run.summary.done == 1
    assert _probe_moves(run.machine)[0].outcome is MotionOutcome.FINISHED
