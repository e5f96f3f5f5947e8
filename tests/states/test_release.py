"""``Work_Transfer_Release`` of the tool cell books its job once the jaws have let the
tool go and leaves the rest of the opening running; the next opener waits for it."""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from types import SimpleNamespace
from typing import Any, ClassVar

import numpy as np
import pytest
from carryfakes import _Arm, _Jobs, _Planner

from common.errors import DriverError
from drivers.base import GripperStatus, GripResult, JointPath
from states.base import RunState, StepContext
from states.services import CellPlan, GraspSpec, JobInfo, LoadChange, LoadCheck, Segment, Target
from states.table import Event
from states.work import RELEASE_LET_GO_M, TransferRelease

HELD_M = 0.030


class _SlowJaws:
    """Jaws holding a tool at ``HELD_M`` that open at ``speed_m_s``; they feel the tool
    until they stand 2 mm past it. ``fail_at_m``: the open raises once that wide."""

    def __init__(self, speed_m_s: float = 0.05, fail_at_m: float | None = None) -> None:
        self.speed_m_s, self.fail_at_m = speed_m_s, fail_at_m
        self._t0: float | None = None
        self._goal_m = HELD_M
        self.open_ended = threading.Event()

    def width_m(self) -> float:
        if self._t0 is None:
            return HELD_M
        return min(HELD_M + self.speed_m_s * (time.monotonic() - self._t0), self._goal_m)

    def status(self) -> GripperStatus:
        w = self.width_m()
        return GripperStatus(True, w < HELD_M + 0.002, w)

    def open(self, width_m: float, timeout_s: float) -> GripResult:
        self._goal_m, self._t0 = width_m, time.monotonic()
        try:
            while self.width_m() < width_m - 1e-9:
                if self.fail_at_m is not None and self.width_m() >= self.fail_at_m:
                    raise DriverError("gripper fault 0x0A: overcurrent", "finray")
                time.sleep(0.005)
            return GripResult(False, width_m, 0.0)
        finally:
            self.open_ended.set()


def _ctx(jaws: _SlowJaws, cell: Any = "tools") -> StepContext:
    arm = _Arm(0.1)
    plan = CellPlan(
        ok=True,
        grasp=GraspSpec("finray", HELD_M, 0.02, 20.0, 0.05, 0.03, 0.015),
        carry=(Segment("picker", JointPath(((1.0,) * 6,), 1.0, "carry:1")),),
        release_width_m=0.10,
    )
    services: Any = SimpleNamespace(
        devices=SimpleNamespace(gripper=lambda role: jaws, arm=lambda role: arm),
        jobs=_Jobs(), planner=_Planner(), load_check=None,
    )  # fmt: skip
    job = JobInfo(7, "wrench", "obj1", 0, {})
    return StepContext(cell, services, RunState(job=job, plan=plan), time.monotonic() + 10.0)


def test_the_job_is_booked_once_the_jaws_let_go_and_the_opening_runs_on() -> None:
    """70 mm of opening at 50 mm/s takes 1.4 s; the tool is let go 8 mm into it: the
    release books the job long before the jaws are open, and the next opener waits for
    them (and finds them at the release's width)."""
    jaws = _SlowJaws()
    ctx = _ctx(jaws)
    t0 = time.monotonic()
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    released_s = time.monotonic() - t0
    assert ("finish done", 7) in ctx.services.jobs.calls  # type: ignore[attr-defined]
    assert released_s < 1.0
    assert jaws.width_m() >= HELD_M + RELEASE_LET_GO_M
    opening = ctx.run.jaws_opening
    assert opening is not None
    assert not opening.done
    assert TransferRelease().wait_jaws(ctx) is None
    assert jaws.open_ended.is_set()
    assert abs(jaws.width_m() - 0.10) < 1e-6
    assert ctx.run.jaws_opening is None


def test_an_opening_that_fails_after_the_release_is_the_next_openers_fault() -> None:
    """The jaws let go, then the drive faults on the way open: the job stays booked (its
    tool fell) and the fault is the next state's, with the driver's words."""
    jaws = _SlowJaws(fail_at_m=0.06)
    ctx = _ctx(jaws)
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    out = TransferRelease().wait_jaws(ctx)
    assert out is not None
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert "overcurrent" in out.fault.detail
    assert ("finish done", 7) in ctx.services.jobs.calls  # type: ignore[attr-defined]


def test_the_log_cells_release_waits_for_the_whole_opening() -> None:
    """The log cell's jaws open fully before its job is booked (its arm moves on next)."""
    jaws = _SlowJaws(speed_m_s=0.2)
    ctx = _ctx(jaws, cell="logs")
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert jaws.open_ended.is_set()
    assert ctx.run.jaws_opening is None


def test_jaws_that_have_not_let_go_when_the_time_runs_out_are_a_timeout() -> None:
    """Jaws that open far too slowly for the step's deadline: a ``timeout`` with the
    widths (not "still reports its object"), nothing booked, the opening left for the
    next opener to wait for."""
    jaws = _SlowJaws(speed_m_s=0.001)
    ctx = _ctx(jaws)
    ctx.deadline_mono_s = time.monotonic() + 0.2
    out = TransferRelease().on_enter(ctx)
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause.value == "timeout"
    assert "had not let the tool go" in out.fault.detail
    assert "of the 30 mm they held, they feel the tool" in out.fault.detail
    assert ("finish done", 7) not in ctx.services.jobs.calls  # type: ignore[attr-defined]
    assert ctx.run.jaws_opening is not None


# ---------------------------------------------------------------- weighing the release

N_M_PER_KG = 10.0  # the fake arm's second joint: this much torque per kg it holds


class _WeighingArm(_Arm):
    """An arm over the bin whose second joint holds ``holding_kg`` while the jaws still
    hold the tool (``_SlowJaws`` feel it), nothing more once they let go."""

    def __init__(
        self, jaws: _SlowJaws, holding_kg: float, fail: bool = False, sway: bool = False
    ) -> None:
        super().__init__(0.1)
        self.jaws, self.holding_kg, self.fail, self.sway = jaws, holding_kg, fail, sway
        self.reads = 0

    def joint_torques_nm(self) -> np.ndarray:
        self.reads += 1
        if self.fail:
            raise DriverError("no answer to getJointCurrents", "aubo_i5")
        held = self.jaws.status().object_detected
        swaying = 0.5 * self.reads if self.sway else 0.0  # never at rest
        return np.array(
            [swaying, 20.0 + (N_M_PER_KG * self.holding_kg if held else 0.0), 0, 0, 0, 0]
        )


class _Scale:
    """``LoadModel`` of the fake arm: the second joint's change, at 10 N m per kg."""

    def class_mass_kg(self, label: str) -> float | None:
        return {"wrench": 0.5, "hammer": 1.25}.get(label)

    def label_by_mass(self, mass_kg: float) -> str:
        return "wrench"

    def load_left(
        self, role: str, q: tuple[float, ...], before: tuple[float, ...], after: tuple[float, ...]
    ) -> LoadChange:
        return LoadChange((before[1] - after[1]) / N_M_PER_KG, 0.0)

    def load_held(self, role: str, q: Any, torques: tuple[float, ...]) -> LoadChange | None:
        return None  # no empty arm learnt: what the jaws hold over the bin is not weighed


def _weighed_ctx(
    holding_kg: float, fail: bool = False, fell: bool = False, sway: bool = False
) -> StepContext:
    jaws = _SlowJaws()
    ctx = _ctx(jaws)
    arm = _WeighingArm(jaws, holding_kg, fail, sway)
    ctx.services.devices.arm = lambda role: arm  # type: ignore[attr-defined]
    ctx.services.load_check = LoadCheck(_Scale())  # type: ignore[misc]
    ctx.run.target = Target("obj1", "wrench", 0.9, np.eye(4), (0.2, 0.03, 0.02))
    ctx.run.last_picked_key = "obj1"
    if fell:  # the tool fell into its bin in the carry: the release was begun then
        assert ctx.run.job is not None
        ctx.run.job = replace(ctx.run.job, release_begun=True)
    return ctx


def test_a_release_heavier_than_its_tool_is_left_for_the_next_look() -> None:
    """The jaws let go of 1.0 kg over the wrench bin (a wrench weighs 0.5): the job is
    booked done as ever, and what else went in is left for the next look to book."""
    ctx = _weighed_ctx(1.0)
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert ("finish done", 7) in ctx.services.jobs.calls  # type: ignore[attr-defined]
    load = ctx.run.unnamed_load
    assert load is not None
    assert (load.pick_key, load.job_id, load.bin_label) == ("obj1", 7, "wrench")
    assert load.weighed_kg == pytest.approx(1.0)
    assert load.expected_kg == pytest.approx(0.5)
    TransferRelease().wait_jaws(ctx)


@pytest.mark.parametrize("holding_kg", [0.5, 0.62, 0.0])
def test_a_release_that_weighs_its_tool_or_less_leaves_nothing(holding_kg: float) -> None:
    """Its own weight, within the tolerance, or nothing at all (a lighter release is
    no object the book misses): nothing is left for the next look."""
    ctx = _weighed_ctx(holding_kg)
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert ctx.run.unnamed_load is None
    TransferRelease().wait_jaws(ctx)


def test_a_failed_torque_read_never_stops_the_release() -> None:
    """The arm does not answer the torque read: the release books its job, unweighed."""
    ctx = _weighed_ctx(1.0, fail=True)
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert ("finish done", 7) in ctx.services.jobs.calls  # type: ignore[attr-defined]
    assert ctx.run.unnamed_load is None
    TransferRelease().wait_jaws(ctx)


def test_a_tool_that_fell_into_its_bin_is_not_weighed() -> None:
    """The tool left the jaws over its bin during the carry: the jaws open on nothing,
    and there is nothing to weigh (no torque is read)."""
    ctx = _weighed_ctx(1.0, fell=True)
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert ctx.services.devices.arm("picker").reads == 0  # type: ignore[attr-defined]
    assert ctx.run.unnamed_load is None
    TransferRelease().wait_jaws(ctx)


def test_an_arm_that_does_not_come_to_rest_is_not_weighed() -> None:
    """Torques that keep changing (the arm still swinging over the bin): the release
    books its job after at most the settling time, unweighed."""
    ctx = _weighed_ctx(1.0, sway=True)
    t0 = time.monotonic()
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    assert time.monotonic() - t0 < 1.0
    assert ("finish done", 7) in ctx.services.jobs.calls  # type: ignore[attr-defined]
    assert ctx.run.unnamed_load is None
    TransferRelease().wait_jaws(ctx)


def test_a_release_that_weighs_as_another_class_puts_its_job_back() -> None:
    """A hammer's job lets go of 0.5 kg over the hammer bin: a wrench by its weight, not
    the 1.25 kg hammer (B68gt scene 24708: the grasp lifted a wrench hanging off the
    hammer, and the hammer stayed behind). The job is not booked done: it is pending
    again, saying why, and the whole load is left for the next look, with nothing of the
    job's own in it."""
    ctx = _weighed_ctx(0.5)
    assert ctx.run.job is not None
    ctx.run.job = replace(ctx.run.job, label="hammer")
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    calls = ctx.services.jobs.calls  # type: ignore[attr-defined]
    assert ("finish done", 7) not in calls
    assert ("requeue", 7) in calls
    assert "a wrench by its weight" in ctx.services.jobs.notes[7]  # type: ignore[attr-defined]
    load = ctx.run.unnamed_load
    assert load is not None
    assert load.job_requeued
    assert (load.job_id, load.bin_label) == (7, "hammer")
    assert load.weighed_kg == pytest.approx(0.5)
    assert load.expected_kg == 0.0
    assert ctx.run.job is None
    TransferRelease().wait_jaws(ctx)


class _NearestScale(_Scale):
    """Names the class nearest a weight, as the cell's ``LoadModel`` does."""

    MASS_KG: ClassVar[dict[str, float]] = {"wrench": 0.5, "pliers": 0.62, "hammer": 1.25}

    def label_by_mass(self, mass_kg: float) -> str:
        return min(self.MASS_KG, key=lambda c: abs(self.MASS_KG[c] - mass_kg))


@pytest.mark.parametrize("rider", [False, True])
def test_a_release_of_two_of_its_class_is_not_taken_for_one_of_another(rider: bool) -> None:
    """A wrench's job lets go of 1.0 kg over the wrench bin, which is a hammer's weight
    within the release's tolerance. Where the lift weighed a wrench riding on it
    (``meta["rider_kg"]``), both went in: the job is done, and what the rider weighs is
    left for the next look to book (``Perceive``: the gone wrench, done). Where the lift
    said nothing of a rider, 1.0 kg is a hammer by its weight: the job is put back."""
    ctx = _weighed_ctx(1.0)
    ctx.services.load_check = LoadCheck(_NearestScale())  # type: ignore[misc]
    assert ctx.run.plan is not None
    if rider:
        ctx.run.plan = replace(ctx.run.plan, meta={**ctx.run.plan.meta, "rider_kg": 0.49})
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    calls = ctx.services.jobs.calls  # type: ignore[attr-defined]
    load = ctx.run.unnamed_load
    assert load is not None
    assert load.weighed_kg == pytest.approx(1.0)
    if rider:
        assert ("finish done", 7) in calls
        assert not load.job_requeued
        assert load.expected_kg == pytest.approx(0.5)
    else:
        assert ("requeue", 7) in calls
        assert load.job_requeued
    TransferRelease().wait_jaws(ctx)


class _HeldScale(_Scale):
    """Weighs what the jaws hold against the empty arm (20 N m), names the class nearest
    it, and carries on to any bin (``LoadModel.load_held``, ``recarry``)."""

    MASS_KG: ClassVar[dict[str, float]] = {"wrench": 0.5, "pliers": 0.62, "hammer": 1.25}

    def class_mass_kg(self, label: str) -> float | None:
        return self.MASS_KG.get(label)

    def label_by_mass(self, mass_kg: float) -> str:
        return min(self.MASS_KG, key=lambda c: abs(self.MASS_KG[c] - mass_kg))

    def load_held(self, role: str, q: Any, torques: tuple[float, ...]) -> LoadChange | None:
        return LoadChange((torques[1] - 20.0) / N_M_PER_KG, 0.0)

    def recarry(
        self,
        label: str,
        role: str,
        q: Any,
        force_n: float,
        centre_tcp_m: Any = None,
        mass_kg: float | None = None,
    ) -> tuple[Segment, ...]:
        return (Segment(role, JointPath(((2.0,) * 6,), 1.0, f"carry:to-{label}")),
                Segment(role, JointPath(((2.1,) * 6,), 1.0, f"release:to-{label}")))  # fmt: skip


@pytest.mark.parametrize(
    ("label", "holding_kg", "to"),
    [
        ("hammer", 0.5, "wrench"),
        ("wrench", 0.615, "pliers"),  # B76 26509: a pliers seen as a wrench
        ("hammer", 1.25, None),
        ("hammer", 0.9, None),  # no class's weight
        ("wrench", 0.56, None),  # between the two: not sure
    ],
)
@pytest.mark.parametrize("carry_segments", [1, 2])
def test_a_tool_that_weighs_as_another_class_over_the_bin_is_carried_on_to_its_own(
    label: str, holding_kg: float, to: str | None, carry_segments: int
) -> None:
    """B75 scene 26305: a wrench lifted with a rider weighed a hammer and went to the
    hammer bin; the rider fell off in the carry. Over the bin, before the jaws open,
    they hold 0.5 kg, a wrench twice over: the arm goes back up the release's way down,
    on to the wrench bin, the job is relabelled and booked done there (it weighs a
    wrench). Its own weight, or one that names no class surely, is let go where it is.
    The shipped config lets go where the carry ends (one segment, no line down): the
    carry on starts where the arm stands."""
    ctx = _weighed_ctx(holding_kg)
    assert ctx.run.job is not None
    assert ctx.run.plan is not None
    ctx.run.job = replace(ctx.run.job, label=label)
    two = (Segment("picker", JointPath(((1.0,) * 6,), 1.0, "carry:1")),
           Segment("picker", JointPath(((1.1,) * 6,), 1.0, "release:1")))  # fmt: skip
    two = two[:carry_segments]
    ctx.run.plan = replace(ctx.run.plan, carry=two)
    ctx.services.load_check = LoadCheck(_HeldScale(), redirect_over_bin=True)  # type: ignore[misc]
    assert TransferRelease().on_enter(ctx).event == Event.RELEASED
    calls = ctx.services.jobs.calls  # type: ignore[attr-defined]
    relabels = [c for c, _ in calls if c.startswith("relabel")]
    if to is None:
        assert relabels == []
        assert ctx.run.plan is None or ctx.run.plan.carry == two
    else:
        assert relabels == [f"relabel {to}"]
        assert "carried on to its bin" in ctx.services.jobs.notes[7]  # type: ignore[attr-defined]
        assert ctx.services.devices.arm("picker").q == (2.1,) * 6  # in the wrench bin
        assert ("finish done", 7) in calls
        assert ("requeue", 7) not in calls
    TransferRelease().wait_jaws(ctx)
