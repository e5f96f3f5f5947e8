"""The next look begun during the carry (``states.lookahead``): it starts once the arm
is over the bin, out of the camera's view, and only a booked release makes it the next
``Perceive``'s."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace
from typing import Any

from carryfakes import Q_BIN, Q_LIFT, _Arm, _Jaws, _Jobs, _Planner

from drivers.base import JointPath
from states.base import RunState, StepContext
from states.lookahead import Lookahead
from states.services import CellPlan, GraspSpec, JobInfo, Percept, Segment
from states.table import Event
from states.work import TransferCarry, TransferRelease

Q_OVER = (1.0,) * 6
Q_DOWN = (1.1,) * 6


class _Perception:
    """Records where the arm was when it was asked to look."""

    source = "fake"

    def __init__(self, arm: _Arm, fail: bool = False) -> None:
        self.arm, self.fail = arm, fail
        self.looks: list[tuple[float, ...]] = []
        self.threads: list[str] = []
        self.at_mono_s: list[float] = []

    def perceive(self, cell: Any, timeout_s: float) -> Percept:
        self.looks.append(tuple(self.arm.q))
        self.at_mono_s.append(time.monotonic())
        self.threads.append(threading.current_thread().name)
        if self.fail:
            raise RuntimeError("camera unplugged")
        return Percept(targets=(), quality_ok=True, frames_used=1, source="fake")


def _ctx(ahead: bool, holds_after_open: bool = False, one_move: bool = False) -> StepContext:
    arm = _Arm(0.4 if one_move else 0.1)
    jaws = _Jaws(arm, None)
    if holds_after_open:  # a tool wedged in the fingers: the release fails
        jaws.open = lambda width_m, timeout_s: jaws.status()  # type: ignore[method-assign]
    carry = (
        (Segment("picker", JointPath((Q_BIN,), 1.0, "carry:1")),)
        if one_move
        else (
            Segment("picker", JointPath((Q_OVER,), 1.0, "carry:1")),
            Segment("picker", JointPath((Q_DOWN,), 1.0, "release:1")),
        )
    )
    plan = CellPlan(
        ok=True,
        grasp=GraspSpec("finray", 0.12, 0.02, 20.0, 0.05, 0.03, 0.015),
        carry=carry,
        release_width_m=0.12,
    )
    services: Any = SimpleNamespace(
        devices=SimpleNamespace(gripper=lambda role: jaws, arm=lambda role: arm),
        jobs=_Jobs(), planner=_Planner(), grip_watch_period_s=0.01,
        perception=_Perception(arm), perceive_while_carrying=ahead, perceive_timeout_s=5.0,
        load_check=None,
    )  # fmt: skip
    job = JobInfo(7, "wrench", "obj1", 0, {})
    return StepContext("tools", services, RunState(job=job, plan=plan), time.monotonic() + 5.0)


def test_the_next_look_begins_over_the_bin_and_a_booked_release_makes_it_usable() -> None:
    """The look is taken in its own thread with the arm over the bin (after the carry's
    first segment, before the release's descent); the release books the job and marks
    the look the next Perceive's."""
    ctx = _ctx(ahead=True)
    assert TransferCarry().on_enter(ctx).event == Event.CARRIED
    ahead = ctx.run.lookahead
    assert isinstance(ahead, Lookahead)
    assert ahead.wait(2.0)
    perception = ctx.services.perception
    assert perception.looks == [Q_OVER]  # type: ignore[attr-defined]
    assert perception.threads == ["perceive-ahead"]  # type: ignore[attr-defined]
    assert not ahead.usable()  # not before the job is booked
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert ctx.run.lookahead is ahead  # it outlives the job
    assert ahead.usable()
    assert ahead.percept is not None
    assert ahead.percept.source == "fake"


def test_a_carry_in_one_move_begins_the_look_once_the_arm_is_over_the_bin() -> None:
    """No descent after the carry: the watch begins the look from its own thread as soon
    as the arm, still holding, is over the bin (the fake arm is there half-way through
    its 0.4 s move), before the move has ended; once only."""
    ctx = _ctx(ahead=True, one_move=True)
    old = Lookahead(ctx.services.perception, "tools", 1.0)  # a look a fault left unused
    ctx.run.lookahead = old
    assert TransferCarry().on_enter(ctx).event == Event.CARRIED
    ahead = ctx.run.lookahead
    assert ahead is not old
    assert isinstance(ahead, Lookahead)
    assert ahead.wait(2.0)
    perception: Any = ctx.services.perception
    arm: Any = perception.arm
    assert perception.looks == [Q_LIFT, Q_BIN]  # the old look, then the new one
    assert perception.at_mono_s[1] < arm.started_mono_s + arm.move_s
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert ahead.usable()
    assert not old.usable()  # never marked by a later release


def test_a_release_that_fails_leaves_the_look_unused_and_no_look_without_the_switch() -> None:
    """A tool still in the jaws after opening: the release faults and the look stays
    invalid (the next Perceive looks afresh); without the switch no look is begun; a
    look that failed is never usable."""
    ctx = _ctx(ahead=True, holds_after_open=True)
    assert TransferCarry().on_enter(ctx).event == Event.CARRIED
    assert TransferRelease().on_enter(ctx).event == Event.FAULT
    assert ctx.run.lookahead is not None
    assert ctx.run.lookahead.wait(2.0)
    assert not ctx.run.lookahead.usable()
    off = _ctx(ahead=False)
    assert TransferCarry().on_enter(off).event == Event.CARRIED
    assert off.run.lookahead is None
    assert off.services.perception.looks == []  # type: ignore[attr-defined]
    broken = Lookahead(_Perception(_Arm(0.1), fail=True), "tools", 1.0)
    assert broken.wait(2.0)
    broken.valid = True
    assert not broken.usable()
    assert isinstance(broken.error, RuntimeError)
