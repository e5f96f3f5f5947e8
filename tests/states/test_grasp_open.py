"""``Grasp_Open``: the jaws open at the pregrasp before the arm descends with them."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

from drivers.base import GripperStatus, GripResult, JointPath, MotionOutcome, MotionResult
from states.base import RunState, StepContext
from states.grasp import GraspOpen
from states.services import CellPlan, GraspSpec, Segment
from states.table import Event


class _Jaws:
    def __init__(self, events: list[str]) -> None:
        self.events = events

    def status(self) -> GripperStatus:
        return GripperStatus(True, False, 0.01)

    def open(self, width_m: float, timeout_s: float) -> GripResult:
        self.events.append(f"open {width_m:.2f}")
        return GripResult(False, width_m, 0.0)


class _Arm:
    name = "arm"

    def __init__(self, events: list[str], outcome: MotionOutcome) -> None:
        self.events = events
        self.outcome = outcome

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        self.events.append(f"move {path.label}")
        return MotionResult(self.outcome, (0.0,) * 6, 0.0, "")


def _ctx(events: list[str], outcome: MotionOutcome = MotionOutcome.FINISHED) -> StepContext:
    jaws, arm = _Jaws(events), _Arm(events, outcome)
    devices = SimpleNamespace(gripper=lambda role: jaws, arm=lambda role: arm)
    spec = GraspSpec("finray", 0.12, 0.0, 20.0, 0.05, 0.03, 0.015)
    plan = CellPlan(
        ok=True,
        approach=(Segment("picker", JointPath(((0.0,) * 6,), 1.0, "pregrasp:1")),),
        descend=(Segment("picker", JointPath(((0.1,) * 6,), 0.5, "grasp:1")),),
        grasp=spec,
    )
    services: Any = SimpleNamespace(devices=devices)
    return StepContext("tools", services, RunState(plan=plan), time.monotonic() + 5.0)


def test_the_jaws_open_before_the_descent_and_only_then_the_arm_goes_down() -> None:
    """``Grasp_Open`` opens the jaws to the plan's width, then runs the descent."""
    events: list[str] = []
    out = GraspOpen().on_enter(_ctx(events))
    assert out.event == Event.OPENED
    assert events == ["open 0.12", "move grasp:1"]


def test_a_descent_that_faults_is_a_fault_of_grasp_open() -> None:
    """A descent that ends in a drive fault is a ``driver_fault`` raised by ``Grasp_Open``."""
    events: list[str] = []
    out = GraspOpen().on_enter(_ctx(events, MotionOutcome.FAULT))
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause.value == "driver_fault"
    assert out.fault.state == "Grasp_Open"
    assert events == ["open 0.12", "move grasp:1"]
