"""``Grasp_Open``: the jaws open at the pregrasp before the arm descends with them; with
``open_while_approaching`` they open during the ``Approach`` instead (and only there)."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace
from typing import Any

from common.errors import DriverError
from drivers.base import GripperStatus, GripResult, JointPath, MotionOutcome, MotionResult
from states.approach import Approach
from states.base import RunState, StepContext
from states.grasp import GraspOpen
from states.services import CellPlan, GraspSpec, Segment
from states.table import Event


class _Jaws:
    name = "finray"

    def __init__(self, events: list[str], fails: bool = False) -> None:
        self.events = events
        self.fails = fails
        self.stuck_at_m: float | None = None  # the jaws stop here, touching something
        self.threads: list[str] = []

    def status(self) -> GripperStatus:
        return GripperStatus(True, False, 0.01)

    def open(self, width_m: float, timeout_s: float) -> GripResult:
        self.threads.append(threading.current_thread().name)
        time.sleep(0.05)  # the stepper takes a while: the arm's move goes on meanwhile
        self.events.append(f"open {width_m:.2f}")
        if self.fails:
            raise DriverError("no answer on /dev/pts/9", "finray")
        if self.stuck_at_m is not None:
            return GripResult(True, self.stuck_at_m, 0.0)
        return GripResult(False, width_m, 0.0)


class _Arm:
    name = "arm"

    def __init__(self, events: list[str], outcome: MotionOutcome, move_s: float = 0.0) -> None:
        self.events = events
        self.outcome = outcome
        self.move_s = move_s
        self.paths: list[JointPath] = []
        self._stop = threading.Event()

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        """Like the driver: a path that runs on (``then``) goes past its join only once
        its gate is set, and a stop ends it there."""
        self.paths.append(path)
        self.events.append(f"move {path.label}")
        if self._stop.wait(self.move_s):
            self.events.append(f"stopped {path.label}")
            return MotionResult(MotionOutcome.STOPPED, (0.0,) * 6, 0.0, "stop requested")
        if path.then is not None:
            gate = path.then_gate
            while gate is not None and not gate.wait(0.01):
                if self._stop.is_set():
                    self.events.append(f"stopped at the join of {path.label}")
                    return MotionResult(MotionOutcome.STOPPED, (0.0,) * 6, 0.0, "stop requested")
            self.events.append(f"on into {path.then.label}")
        self.events.append(f"moved {path.label}")
        return MotionResult(self.outcome, (0.0,) * 6, 0.0, "")

    def stop_now(self) -> None:
        self._stop.set()


def _ctx(
    events: list[str],
    outcome: MotionOutcome = MotionOutcome.FINISHED,
    ahead: bool = False,
    jaws_fail: bool = False,
    through: bool = False,
    move_s: float | None = None,
) -> StepContext:
    move_s = (0.2 if ahead else 0.0) if move_s is None else move_s
    jaws, arm = _Jaws(events, jaws_fail), _Arm(events, outcome, move_s)
    devices = SimpleNamespace(gripper=lambda role: jaws, arm=lambda role: arm)
    spec = GraspSpec("finray", 0.12, 0.0, 20.0, 0.05, 0.03, 0.015)
    down = JointPath(((0.1,) * 6,), 0.5, "grasp:1")
    pre = JointPath(((0.0,) * 6,), 1.0, "pregrasp:1", then=down if through else None)
    plan = CellPlan(
        ok=True,
        approach=(Segment("picker", pre),),
        descend=(Segment("picker", down),),
        grasp=spec,
    )
    services: Any = SimpleNamespace(devices=devices, open_while_approaching=ahead)
    return StepContext("tools", services, RunState(plan=plan), time.monotonic() + 5.0)


def test_the_jaws_open_before_the_descent_and_only_then_the_arm_goes_down() -> None:
    """``Grasp_Open`` opens the jaws to the plan's width, then runs the descent."""
    events: list[str] = []
    out = GraspOpen().on_enter(_ctx(events))
    assert out.event == Event.OPENED
    assert events == ["open 0.12", "move grasp:1", "moved grasp:1"]


def test_a_descent_that_faults_is_a_fault_of_grasp_open() -> None:
    """A descent that ends in a drive fault is a ``driver_fault`` raised by ``Grasp_Open``."""
    events: list[str] = []
    out = GraspOpen().on_enter(_ctx(events, MotionOutcome.FAULT))
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause.value == "driver_fault"
    assert out.fault.state == "Grasp_Open"
    assert events == ["open 0.12", "move grasp:1", "moved grasp:1"]


def test_the_jaws_open_while_the_arm_approaches_and_grasp_open_only_descends() -> None:
    """With the switch, the jaws open in their own thread during the approach's move
    (the open ends before the move does) and ``Grasp_Open`` does not open them again;
    a second Approach/Open pair opens once more (the opening is taken, not kept)."""
    events: list[str] = []
    ctx = _ctx(events, ahead=True)
    run: Any = ctx.run
    assert Approach().on_enter(ctx).event == Event.ARRIVED
    assert events == ["move pregrasp:1", "open 0.12", "moved pregrasp:1"]
    assert run.opened_in_approach_m == 0.12
    jaws: Any = ctx.services.devices.gripper("finray")
    assert jaws.threads == ["open-ahead"]
    assert GraspOpen().on_enter(ctx).event == Event.OPENED
    assert events[3:] == ["move grasp:1", "moved grasp:1"]
    assert run.opened_in_approach_m is None
    assert GraspOpen().on_enter(ctx).event == Event.OPENED  # not opened in an approach
    assert events[5:] == ["open 0.12", "move grasp:1", "moved grasp:1"]


def test_jaws_that_fail_to_open_during_the_approach_are_its_driver_fault() -> None:
    """The gripper's error stops the arm's move and ends the Approach as a
    ``driver_fault`` naming the device (not as the stop it caused); the jaws are not
    taken as open, so ``Grasp_Open`` would open."""
    events: list[str] = []
    ctx = _ctx(events, ahead=True, jaws_fail=True)
    out = Approach().on_enter(ctx)
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause.value == "driver_fault"
    assert out.fault.state == "Approach"
    assert "finray" in out.fault.detail
    assert "/dev/pts/9" in out.fault.detail
    assert ctx.run.opened_in_approach_m is None
    assert events[-1] == "stopped pregrasp:1"


def test_without_the_switch_the_approach_leaves_the_jaws_alone() -> None:
    """Switch off: the Approach only moves; ``Grasp_Open`` opens."""
    events: list[str] = []
    ctx = _ctx(events)
    assert Approach().on_enter(ctx).event == Event.ARRIVED
    assert events == ["move pregrasp:1", "moved pregrasp:1"]
    assert ctx.run.opened_in_approach_m is None


def test_an_approach_that_runs_on_into_the_descent_goes_down_once_the_jaws_are_open() -> None:
    """A plan whose move to the pregrasp runs on into the descent (``JointPath.then``):
    the arm goes past the pregrasp only once the jaws have opened (the opening takes
    longer than the move here), and ``Grasp_Open`` has nothing left to do."""
    events: list[str] = []
    ctx = _ctx(events, ahead=True, through=True, move_s=0.0)
    run: Any = ctx.run
    assert Approach().on_enter(ctx).event == Event.ARRIVED
    assert events == ["move pregrasp:1", "open 0.12", "on into grasp:1", "moved pregrasp:1"]
    arm: Any = ctx.services.devices.arm("picker")
    gate = arm.paths[0].then_gate
    assert gate is not None
    assert gate.is_set()
    assert run.descended_in_approach
    assert GraspOpen().on_enter(ctx).event == Event.OPENED
    assert len(events) == 4  # neither opened nor moved again
    assert not run.descended_in_approach


def test_jaws_that_fail_to_open_stop_an_approach_before_its_descent() -> None:
    """The opening's error stops the arm at the join (it never goes down with the jaws
    not open), and the approach's fault is the gripper's, not the stop it caused."""
    events: list[str] = []
    ctx = _ctx(events, ahead=True, jaws_fail=True, through=True, move_s=0.0)
    out = Approach().on_enter(ctx)
    assert out.fault is not None
    assert out.fault.cause.value == "driver_fault"
    assert "/dev/pts/9" in out.fault.detail
    assert "stopped at the join of pregrasp:1" in events
    assert "on into grasp:1" not in events
    assert not ctx.run.descended_in_approach


def test_an_approach_that_opens_no_jaws_stops_at_the_pregrasp() -> None:
    """Switch off: nothing opens the jaws on the way, so the move runs no further than
    the pregrasp (its ``then`` dropped) and ``Grasp_Open`` opens and descends."""
    events: list[str] = []
    ctx = _ctx(events, through=True)
    assert Approach().on_enter(ctx).event == Event.ARRIVED
    arm: Any = ctx.services.devices.arm("picker")
    assert arm.paths[0].then is None
    assert GraspOpen().on_enter(ctx).event == Event.OPENED
    assert events == [
        "move pregrasp:1",
        "moved pregrasp:1",
        "open 0.12",
        "move grasp:1",
        "moved grasp:1",
    ]


def test_jaws_that_stop_short_of_their_opening_have_not_opened() -> None:
    """Jaws that end their opening at 96 mm of the planned 120 mm, touching something (a
    tool wedged between the fingers), did not open: the arm stops at the join and the
    approach's fault says where the jaws stood."""
    events: list[str] = []
    ctx = _ctx(events, ahead=True, through=True, move_s=0.0)
    jaws: Any = ctx.services.devices.gripper("finray")
    jaws.stuck_at_m = 0.096
    out = Approach().on_enter(ctx)
    assert out.fault is not None
    assert out.fault.cause.value == "driver_fault"
    assert "stopped at 96 mm opening to 120 mm, touching something" in out.fault.detail
    assert "on into grasp:1" not in events
    assert ctx.run.opened_in_approach_m is None
