"""``Grasp_Lift`` weighs the lifted tool against the empty arm ``SelfCheck`` learnt, and
``SelfCheck`` learns it: a tool that weighs as another class goes to that class's bin,
its job relabelled; anything the weighing cannot tell changes nothing."""

from __future__ import annotations

import time
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from common.errors import DriverError
from drivers.base import GripperStatus, JointPath, MotionOutcome, MotionResult
from states.base import RunState, StepContext
from states.faults import FaultCause
from states.grasp import GraspLift
from states.selfcheck import SelfCheck
from states.services import (
    CellPlan,
    EmptyArmFit,
    GraspSpec,
    JobInfo,
    LoadChange,
    LoadCheck,
    Segment,
)
from states.table import Event

MASS_KG = {"drill": 1.8, "hammer": 1.25, "pliers": 0.62, "screwdriver": 0.35, "wrench": 0.5}
N_M_PER_KG = 10.0  # the fake arm's second joint: this much torque per kg it holds


class _Arm:
    """Holds ``holding_kg`` on its second joint; records the moves it is given."""

    def __init__(self, holding_kg: float, fail: bool = False) -> None:
        self.holding_kg, self.fail = holding_kg, fail
        self.q = (0.0,) * 6
        self.moves: list[str] = []

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        self.moves.append(path.label)
        self.q = path.waypoints_rad[-1]
        return MotionResult(MotionOutcome.FINISHED, self.q, 0.01, "")

    def stop_now(self) -> None:
        pass

    def joint_positions_rad(self) -> np.ndarray:
        return np.asarray(self.q, dtype=np.float64)

    def joint_torques_nm(self) -> np.ndarray:
        if self.fail:
            raise DriverError("no answer to getJointCurrents", "aubo_i5")
        return np.array([0.0, 20.0 + N_M_PER_KG * self.holding_kg, 0, 0, 0, 0])


class _Scale:
    """``LoadModel`` of the fake arm: 20 N m on the second joint is the empty arm."""

    def __init__(self, learnt: bool = True, reachable: bool = True, kept: bool = False) -> None:
        self.learnt, self.reachable, self.kept = learnt, reachable, kept
        self.learnt_from: list[int] = []
        self.centres: list[Any] = []  # the held tool's centre each recarry was given
        self.masses: list[float | None] = []  # the load each recarry was timed for

    def class_mass_kg(self, label: str) -> float | None:
        return MASS_KG.get(label)

    def label_by_mass(self, mass_kg: float) -> str:
        return min(MASS_KG, key=lambda c: abs(MASS_KG[c] - mass_kg))

    def load_left(self, role: str, q: Any, before: Any, after: Any) -> LoadChange:
        raise AssertionError("a lift is weighed against the empty arm, not a second read")

    def tare_poses(self, role: str) -> tuple[tuple[float, ...], ...]:
        return tuple((0.1 * i,) * 6 for i in range(1, 5))

    def learn_empty_arm(self, role: str, q: Any, torques: Any) -> EmptyArmFit:
        self.learnt_from.append(len(q))
        return EmptyArmFit(True, len(q), 0.01)

    def empty_arm_checks(self, role: str, q: Any, torques: Any) -> bool:
        return self.kept

    def load_held(self, role: str, q: Any, torques: tuple[float, ...]) -> LoadChange | None:
        if not self.learnt:
            return None
        return LoadChange((torques[1] - 20.0) / N_M_PER_KG, 0.02)

    def recarry(
        self,
        label: str,
        role: str,
        q: Any,
        force_n: float,
        centre_tcp_m: Any = None,
        mass_kg: float | None = None,
    ) -> tuple[Segment, ...]:
        self.centres.append(centre_tcp_m)
        self.masses.append(mass_kg)
        if not self.reachable:
            return ()
        return (Segment(role, JointPath(((2.0,) * 6,), 0.5, f"carry:to-{label}")),)


class _Jobs:
    def __init__(self) -> None:
        self.relabelled: list[tuple[int, str, str]] = []

    def relabel(self, job_id: int, label: str, note: str) -> JobInfo:
        self.relabelled.append((job_id, label, note))
        return JobInfo(job_id, label, "obj1", 0, {})


class _Jaws:
    def __init__(self) -> None:
        self.opened: list[float] = []

    def status(self) -> GripperStatus:
        return GripperStatus(True, not self.opened, 0.03)

    def open(self, width_m: float, timeout_s: float) -> GripperStatus:
        self.opened.append(width_m)
        return GripperStatus(True, False, width_m)


def _ctx(
    label: str, holding_kg: float, scale: _Scale, fail: bool = False, arm: _Arm | None = None
) -> StepContext:
    arm = arm or _Arm(holding_kg, fail)
    jaws = _Jaws()
    devices = SimpleNamespace(arm=lambda role: arm, gripper=lambda role: jaws)
    plan = CellPlan(
        ok=True,
        descend=(Segment("picker", JointPath(((0.2,) * 6,), 0.5, "descend:1")),),
        grasp=GraspSpec("finray", 0.08, 0.0, 20.0, 0.05, 0.03, 0.015),
        lift=(Segment("picker", JointPath(((0.35,) * 6, (0.5,) * 6), 0.5, "lift:1")),),
        carry=(Segment("picker", JointPath(((1.0,) * 6,), 0.5, f"carry:{label}")),),
        meta={"centre_tcp_m": [0.09, 0.0, 0.0]},  # gripped 9 cm off the tool's middle
    )
    services: Any = SimpleNamespace(
        devices=devices, jobs=_Jobs(), hold_s=0.0, load_check=LoadCheck(scale)
    )
    job = JobInfo(7, label, "obj1", 0, {})
    return StepContext("tools", services, RunState(job=job, plan=plan), time.monotonic() + 5.0)


@pytest.mark.parametrize(
    ("label", "kg", "to"),
    [
        ("hammer", 0.61, "pliers"),  # B57 21304: a pliers seen as a hammer
        ("pliers", 0.51, "wrench"),  # a wrench seen as pliers (0.12 kg apart)
        ("wrench", 0.35, "screwdriver"),
        ("wrench", 1.24, "hammer"),  # 0.74 kg more: no tool weighs that, no bolt
        ("wrench", 0.52, None),  # its own weight
        ("pliers", 0.545, None),  # between two classes: not sure enough
        ("wrench", 0.61, None),  # a wrench and a bolt weigh pliers
    ],
)
def test_a_lifted_tool_that_weighs_as_another_class_goes_to_that_bin(
    label: str, kg: float, to: str | None
) -> None:
    ctx = _ctx(label, kg, _Scale())
    assert GraspLift().on_enter(ctx).event == Event.LIFTED
    plan, job = ctx.run.plan, ctx.run.job
    assert plan is not None
    assert job is not None
    relabelled = ctx.services.jobs.relabelled  # type: ignore[attr-defined]
    if to is None:
        assert relabelled == []
        assert plan.carry[0].path.label == f"carry:{label}"
        assert job.label == label
        return
    assert [(j, lab) for j, lab, _ in relabelled] == [(7, to)]
    assert f"not a {label}" in relabelled[0][2]
    # The tool's centre goes over the new bin's centre, as the plan's own carry puts it.
    assert ctx.services.load_check.model.centres == [(0.09, 0.0, 0.0)]  # type: ignore[union-attr,attr-defined]
    assert plan.carry[0].path.label == f"carry:to-{to}"
    assert job.label == to
    assert plan.meta["relabelled_from"] == label


class _SettlingArm(_Arm):
    """Reads ``first_kg`` at its first rest (a reading taken under load, the arm not yet
    still), then what it truly holds."""

    def __init__(self, first_kg: float, holding_kg: float) -> None:
        super().__init__(first_kg)
        self.then_kg = holding_kg

    def joint_positions_rad(self) -> np.ndarray:
        q = super().joint_positions_rad()  # at_rest reads the joints after the torques
        self.holding_kg = self.then_kg
        return q


@pytest.mark.parametrize(
    ("label", "first_kg", "kg", "carry"),
    [
        ("drill", 1.22, 1.805, "carry:drill"),  # CI's sim test: a drill weighed a hammer once
        ("pliers", 0.504, 0.62, "carry:pliers"),  # and a pliers a wrench
        ("pliers", 1.236, 0.63, "carry:pliers"),  # a rider that was not there
        ("pliers", 0.05, 0.61, "carry:pliers"),  # a stone that was the pliers
        ("hammer", 0.61, 0.62, "carry:to-pliers"),  # both readings weigh a pliers
    ],
)
def test_a_lift_weighing_acts_only_when_a_second_reading_agrees(
    label: str, first_kg: float, kg: float, carry: str
) -> None:
    """A weighing that would redirect, set down or refuse the lift is read again; when
    the second reading says otherwise nothing changes: the job keeps its label and its
    carry (the release's weighing checks it over the bin)."""
    arm = _SettlingArm(first_kg, kg)
    ctx = _ctx(label, kg, _Scale(), arm=arm)
    assert GraspLift().on_enter(ctx).event == Event.LIFTED
    assert arm.moves == ["lift:1"]  # no set-down
    assert ctx.run.plan is not None
    assert ctx.run.plan.carry[0].path.label == carry
    relabelled = ctx.services.jobs.relabelled  # type: ignore[attr-defined]
    assert [lab for _, lab, _ in relabelled] == ([] if carry == f"carry:{label}" else ["pliers"])


@pytest.mark.parametrize(
    ("label", "kg"),
    [
        ("screwdriver", 1.0),  # heavier than any but a hammer, near none
        ("pliers", 1.236),  # two pliers weigh a hammer (dev scene 32013)
        ("hammer", 1.79),  # a hammer and a wrench weigh a drill
        ("hammer", 3.11),  # B62 23105: a pliers and the hammer hooked on it
    ],
)
def test_a_lift_with_a_rider_is_set_back_down_where_it_was_picked_not_carried(
    label: str, kg: float
) -> None:
    """Heavier than its label by over ``rider_min_kg`` and weighing as no other class:
    the arm goes back down the lift to the grasp pose, opens, rises clear with nothing,
    and the attempt ends in a ``coordinate_drift`` naming the weight; nothing relabelled."""
    ctx = _ctx(label, kg, _Scale())
    out = GraspLift().on_enter(ctx)
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause is FaultCause.COORDINATE_DRIFT
    assert f"lifted {kg:.3f} kg" in out.fault.detail
    assert "set back down" in out.fault.detail
    arm = ctx.services.devices.arm("picker")
    assert arm.moves == ["lift:1", "set_down:7", "set_down_clear:7"]
    jaws = ctx.services.devices.gripper("finray")
    assert len(jaws.opened) == 1
    assert ctx.services.jobs.relabelled == []  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("label", "kg", "carried"),
    [
        ("wrench", 0.99, True),  # B82 27906: two wrenches, set down twice and left
        ("hammer", 2.47, True),  # two hammers: a drill weighs 1.8 kg
        ("pliers", 1.236, False),  # two pliers or one hammer: not sure, set down
        ("screwdriver", 0.68, False),  # two screwdrivers or a pliers (0.62 kg)
        ("wrench", 0.86, False),  # a wrench and a screwdriver: set down
    ],
)
def test_a_lift_with_a_rider_of_its_own_class_carries_both_to_its_bin(
    label: str, kg: float, carried: bool
) -> None:
    """Twice its label's weight, and no single tool's: a rider of its own class, which
    goes into the same bin. Both are carried there, timed for the two (``recarry`` with
    the weighed load), and the plan says what rides along for the release to expect; a
    weight that one tool of another class has too, or a rider of another class, is set
    back down as before."""
    ctx = _ctx(label, kg, _Scale())
    out = GraspLift().on_enter(ctx)
    scale = ctx.services.load_check.model  # type: ignore[union-attr]
    arm = ctx.services.devices.arm("picker")
    if not carried:
        assert out.event == Event.FAULT
        assert arm.moves == ["lift:1", "set_down:7", "set_down_clear:7"]
        return
    assert out.event == Event.LIFTED
    assert arm.moves == ["lift:1"]
    plan = ctx.run.plan
    assert plan is not None
    assert plan.carry[0].path.label == f"carry:to-{label}"
    assert scale.masses == [pytest.approx(kg)]  # type: ignore[attr-defined]
    assert scale.centres == [(0.09, 0.0, 0.0)]  # type: ignore[attr-defined]
    assert plan.meta["rider_kg"] == pytest.approx(kg - MASS_KG[label], abs=1e-3)
    assert ctx.services.jobs.relabelled == []  # type: ignore[attr-defined]
    assert ctx.run.job is not None
    assert ctx.run.job.label == label


def test_two_of_its_class_the_grip_cannot_carry_are_set_down() -> None:
    """No carry times for the two (``recarry`` returns none: the grip holds them at no
    acceleration): set back down as a rider."""
    ctx = _ctx("wrench", 0.99, _Scale(reachable=False))
    out = GraspLift().on_enter(ctx)
    assert out.fault is not None
    assert "set back down" in out.fault.detail
    assert ctx.services.devices.arm("picker").moves == ["lift:1", "set_down:7", "set_down_clear:7"]


class _BlockedArm(_Arm):
    """Settles short on the way down the set-down (the rider meets the bed first)."""

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        if path.label.startswith("set_down:"):
            self.moves.append(path.label)
            return MotionResult(MotionOutcome.FAULT, self.q, 0.01, "arm settled 0.02 rad short")
        return super().move_path(path, timeout_s)


def test_a_set_down_stopped_by_the_bed_lets_go_there_and_rises_clear() -> None:
    arm = _BlockedArm(1.236)
    ctx = _ctx("pliers", 1.236, _Scale(), arm=arm)
    out = GraspLift().on_enter(ctx)
    assert out.fault is not None
    assert out.fault.cause is FaultCause.COORDINATE_DRIFT
    assert arm.moves == ["lift:1", "set_down:7", "set_down_clear:7"]
    assert len(ctx.services.devices.gripper("finray").opened) == 1


def test_a_lift_a_little_heavier_than_its_label_is_carried() -> None:
    """Under ``rider_min_kg`` over its label (a bolt, the weighing's own error): carried."""
    ctx = _ctx("wrench", 0.5 + 0.14, _Scale())
    assert GraspLift().on_enter(ctx).event == Event.LIFTED
    assert ctx.services.devices.arm("picker").moves == ["lift:1"]


@pytest.mark.parametrize("why", ["nothing learnt", "read fails", "bin unreachable"])
def test_a_lift_the_arm_cannot_weigh_or_redirect_changes_nothing(why: str) -> None:
    scale = _Scale(learnt=why != "nothing learnt", reachable=why != "bin unreachable")
    ctx = _ctx("hammer", 0.61, scale, fail=why == "read fails")
    assert GraspLift().on_enter(ctx).event == Event.LIFTED
    assert ctx.services.jobs.relabelled == []  # type: ignore[attr-defined]
    assert ctx.run.plan is not None
    assert ctx.run.plan.carry[0].path.label == "carry:hammer"


def _selfcheck_ctx(scale: _Scale, holding: bool = False) -> tuple[StepContext, _Arm]:
    arm = _Arm(0.0)
    arm.q = (9.0,) * 6  # away from home: SelfCheck's own clearance moves it first
    jaws = SimpleNamespace(status=lambda: GripperStatus(True, holding, 0.03))
    devices = SimpleNamespace(
        arm=lambda role: arm, gripper=lambda role: jaws, self_check=lambda timeout_s: []
    )
    planner = SimpleNamespace(
        home=lambda role, q: (Segment(role, JointPath(((0.0,) * 6,), 1.0, "home")),),
        retreat=lambda role, q: (),
    )
    jobs = SimpleNamespace(interrupted=lambda: None)
    services: Any = SimpleNamespace(
        devices=devices, planner=planner, jobs=jobs, arm_roles=("picker",),
        gripper_role="finray", load_check=LoadCheck(scale),
    )  # fmt: skip
    return StepContext("tools", services, RunState(), time.monotonic() + 30.0), arm


def test_selfcheck_reads_the_empty_arm_at_each_tare_pose_then_goes_home_once() -> None:
    """The empty arm is read at rest at each tare pose and learnt from, the arm ends at
    home; a second SelfCheck (after an emergency stop) does not read it again."""
    scale = _Scale()
    ctx, arm = _selfcheck_ctx(scale)
    assert SelfCheck().on_enter(ctx).event == Event.SELF_CHECK_PASSED
    assert arm.moves == ["home", "tare:0", "tare:1", "tare:2", "tare:3", "home"]
    assert scale.learnt_from == [4]
    assert arm.q == (0.0,) * 6
    assert SelfCheck().on_enter(ctx).event == Event.SELF_CHECK_PASSED
    assert scale.learnt_from == [4]


class _NoisyScale(_Scale):
    """Its first sweep's reads leave too much unexplained; the second fits."""

    def learn_empty_arm(self, role: str, q: Any, torques: Any) -> EmptyArmFit:
        self.learnt_from.append(len(q))
        ok = len(self.learnt_from) > 1
        return EmptyArmFit(ok, len(q), 0.1 if ok else 0.49, "" if ok else "0.49 N m rms")


def test_selfcheck_sweeps_the_tare_poses_again_when_the_first_reads_do_not_fit() -> None:
    """B78 scene 27102: one sweep's reads left 0.49 N m rms unexplained, the empty arm
    was not learnt and the whole run went unweighed. A second sweep is read and learnt
    from; a third is never made."""
    scale = _NoisyScale()
    ctx, arm = _selfcheck_ctx(scale)
    assert SelfCheck().on_enter(ctx).event == Event.SELF_CHECK_PASSED
    assert scale.learnt_from == [4, 4]
    sweep = ["tare:0", "tare:1", "tare:2", "tare:3", "home"]
    assert arm.moves == ["home", *sweep, *sweep]


def test_selfcheck_holding_a_tool_does_not_learn_the_empty_arm() -> None:
    scale = _Scale()
    ctx, arm = _selfcheck_ctx(scale, holding=True)
    assert SelfCheck().on_enter(ctx).event == Event.SELF_CHECK_PASSED
    assert scale.learnt_from == []
    assert not any(m.startswith("tare") for m in arm.moves)


def test_selfcheck_keeps_an_empty_arm_an_earlier_run_learnt_when_it_still_fits() -> None:
    scale = _Scale(kept=True)
    ctx, arm = _selfcheck_ctx(scale)
    assert SelfCheck().on_enter(ctx).event == Event.SELF_CHECK_PASSED
    assert scale.learnt_from == []
    assert arm.moves == ["home"]


@pytest.mark.parametrize(("kg", "stone"), [(0.048, True), (0.0, True), (0.2, False)])
def test_a_lift_lighter_than_any_tool_is_a_coordinate_drift_never_carried(
    kg: float, stone: bool
) -> None:
    """The jaws lifted 48 g under a pliers label (B64 scene 23703: a stone, booked done as
    the pliers): lighter than the lightest class (a screwdriver, 0.35 kg) by more than
    the release's tolerance is no tool, a ``coordinate_drift`` before any carry; 0.2 kg
    is within it and is carried as before."""
    from states.faults import FaultCause

    ctx = _ctx("pliers", kg, _Scale())
    out = GraspLift().on_enter(ctx)
    if not stone:
        assert out.event == Event.LIFTED
        return
    assert out.event == Event.FAULT
    assert out.fault is not None
    assert out.fault.cause is FaultCause.COORDINATE_DRIFT
    assert "no tool weighs so little" in out.fault.detail
    assert ctx.services.jobs.relabelled == []  # type: ignore[attr-defined]


def test_a_rider_lift_with_no_way_down_is_let_go_by_recover_not_carried() -> None:
    """A plan that does not say where the jaws closed (no descent): no set-down move is
    guessed; the fault says so and ``Recover`` lets go where the arm stands."""
    ctx = _ctx("pliers", 1.236, _Scale())
    assert ctx.run.plan is not None
    ctx.run.plan = replace(ctx.run.plan, descend=())
    out = GraspLift().on_enter(ctx)
    assert out.fault is not None
    assert out.fault.cause is FaultCause.COORDINATE_DRIFT
    assert "no way down" in out.fault.detail
    assert ctx.services.devices.arm("picker").moves == ["lift:1"]
    assert ctx.services.devices.gripper("finray").opened == []


@pytest.mark.parametrize(
    ("kg", "to"),
    [
        (0.61, "pliers"),  # named by its weight, carried to its bin
        (0.36, "screwdriver"),
        (1.79, "drill"),  # planned as the drill: its carry already goes there
        (0.9, None),  # no one tool weighs that: set back down
    ],
)
def test_an_unrecognised_object_is_named_by_its_weight_or_set_back_down(
    kg: float, to: str | None
) -> None:
    """An ``unknown`` job (relief no detection named) lifted: within twice the redirect
    tolerance of a class it is that class's job and goes to that bin; weighing as no one
    tool it is set back down where it was picked, a ``coordinate_drift`` saying so."""
    from states.grasp import UNKNOWN_SET_DOWN
    from states.services import UNKNOWN_LABEL

    ctx = _ctx(UNKNOWN_LABEL, kg, _Scale())
    assert ctx.run.plan is not None
    ctx.run.plan = replace(ctx.run.plan, meta={"planned_as": "drill"})
    out = GraspLift().on_enter(ctx)
    relabelled = ctx.services.jobs.relabelled  # type: ignore[attr-defined]
    arm = ctx.services.devices.arm("picker")
    if to is None:
        assert out.fault is not None
        assert out.fault.cause is FaultCause.COORDINATE_DRIFT
        assert UNKNOWN_SET_DOWN in out.fault.detail
        assert arm.moves == ["lift:1", "set_down:7", "set_down_clear:7"]
        assert relabelled == []
        return
    assert out.event == Event.LIFTED
    assert [lab for _, lab, _ in relabelled] == [to]
    assert "an unrecognised object" in relabelled[0][2]
    assert ctx.run.plan.carry[0].path.label == (
        f"carry:{UNKNOWN_LABEL}" if to == "drill" else f"carry:to-{to}"
    )


@pytest.mark.parametrize("why", ["no load check", "read fails"])
def test_an_unrecognised_object_the_arm_cannot_weigh_is_set_back_down(why: str) -> None:
    """Never carried to a bin its weight did not name."""
    from states.grasp import UNWEIGHED
    from states.services import UNKNOWN_LABEL

    ctx = _ctx(UNKNOWN_LABEL, 0.61, _Scale(), fail=why == "read fails")
    if why == "no load check":
        ctx.services.load_check = None  # type: ignore[misc]
    out = GraspLift().on_enter(ctx)
    assert out.fault is not None
    assert out.fault.cause is FaultCause.COORDINATE_DRIFT
    assert UNWEIGHED in out.fault.detail
    assert ctx.services.devices.arm("picker").moves == ["lift:1", "set_down:7", "set_down_clear:7"]
