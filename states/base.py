"""The state contract: a small class whose ``on_enter`` does one step and returns an outcome.

A state never sleeps or polls: it calls services (whose waits are driver calls with a
timeout, bounded by the state's deadline) and returns ``Outcome(event)`` or
``Outcome.failed(cause, ...)``. The dispatcher in ``controller.machine`` turns that
into the next transition.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import structlog
from numpy.typing import NDArray

from common.errors import DriverError, DriverTimeout
from drivers.base import MotionOutcome
from states.faults import Fault, FaultCause
from states.jaws import JawOpening, let_go_width_m, reraise
from states.lookahead import Lookahead
from states.services import RELEASE_CLEARANCE_M, CellPlan, JobInfo, Segment, Services, Target
from states.table import CellKind, Event


@dataclass(frozen=True)
class Outcome:
    """The event a step ends with, or the fault it raised."""

    event: Event
    fault: Fault | None = None

    @staticmethod
    def failed(cause: FaultCause, state: str, detail: str = "") -> Outcome:
        """A fault outcome."""
        return Outcome(Event.FAULT, Fault(cause, state, detail))


@dataclass(frozen=True)
class UnnamedLoad:
    """A release that let go of more than its tool's class weighs (``Work_Transfer_
    Release``): something went into the bin with it. The next look books it, as the
    tools it finds gone with that pick, or else as an object no look named."""

    pick_key: str  # the picked target's key (``RunState.last_picked_key``)
    job_id: int
    bin_label: str  # the bin it went into: the picked tool's class
    weighed_kg: float  # what left the jaws
    expected_kg: float  # what the picked tool's class weighs
    near_p_base_m: tuple[float, float, float]  # where the picked tool lay
    # The release weighed as another class, not as the job's: the job went back to
    # pending, and the next look decides whether its tool went in (``Perceive``).
    job_requeued: bool = False


@dataclass
class RunState:
    """What the steps of one job hand on to each other (owned by the dispatcher thread)."""

    job: JobInfo | None = None
    target: Target | None = None
    plan: CellPlan | None = None
    joint_index: int = 0
    fault: Fault | None = None
    diagnosis: dict[str, Any] = field(default_factory=dict)
    cycle_start_mono_s: float | None = None
    forced_action: str | None = None
    jobless_faults: int = 0
    milling_errors_m: dict[str, float] = field(default_factory=dict)
    resuming: bool = False  # the job's object was already in the gripper at start-up
    # The tool cell's last look (stable keys only) and the object last picked: a tool seen
    # then, gone now and not the one picked, left the bed with that pick.
    last_seen: dict[str, Target] = field(default_factory=dict)
    last_picked_key: str | None = None
    # That look's measured relief (base frame, m; None when not measured): where a tool
    # seen now stood nothing then, it was moved there.
    last_relief_base_m: NDArray[np.float64] | None = None
    # The next look, begun during the carry (``states.lookahead``); it outlives the job.
    lookahead: Lookahead | None = None
    # The opening the jaws reached during this plan's approach (``Approach``): the grasp's
    # ``Open`` then only descends. Cleared by every Approach and taken by ``Open``.
    opened_in_approach_m: float | None = None
    # The approach ran on into the descent (``JointPath.then``, the jaws open): the
    # grasp's ``Open`` has nothing left to do. Cleared by every Approach, taken by ``Open``.
    descended_in_approach: bool = False
    # The jaws still opening after a release let its tool go (``Work_Transfer_Release``,
    # tool cell); the next ``Approach`` waits for it. It outlives the job.
    jaws_opening: JawOpening | None = None
    # The narrowest the jaws may read while they hold this job's object: the width
    # ``Grasp_Verify`` found, less the squeeze that may still follow (``GraspSpec.
    # squeeze_m``); closing well past it means the object has gone (``states.jaws.
    # hold_lost``).
    held_width_m: float | None = None
    # Per job id, the grasp points (base x, y: a plan's ``grasp_xy_m``) whose attempt
    # failed at the grasp or in the hold (``Recover_Halt`` notes them); the next plan of
    # that job is asked to grip elsewhere first. It outlives the job.
    failed_grasps: dict[int, list[tuple[float, float]]] = field(default_factory=dict)
    # The last release weighed more than its tool: the next look books it. It outlives
    # the job.
    unnamed_load: UnnamedLoad | None = None
    # ``SelfCheck`` has read the empty arm at its tare poses (once a process: the
    # arm does not change after an emergency stop).
    empty_arm_learnt: bool = False

    def clear_job(self) -> None:
        """Forget the current job's working data."""
        self.resuming = False
        self.job = None
        self.target = None
        self.plan = None
        self.opened_in_approach_m = None
        self.descended_in_approach = False
        self.held_width_m = None
        self.joint_index = 0
        self.cycle_start_mono_s = None
        self.milling_errors_m = {}


@dataclass
class StepContext:
    """What ``on_enter`` receives."""

    cell: CellKind
    services: Services
    run: RunState
    deadline_mono_s: float
    stop_requested: Callable[[], bool] = lambda: False

    def remaining_s(self) -> float:
        """Time left before this state's timeout (never below a small floor)."""
        return max(self.deadline_mono_s - time.monotonic(), 0.001)


class State(ABC):
    """Base of every state class. Subclasses set ``path`` and implement ``on_enter``."""

    path: ClassVar[str] = ""

    def __init__(self) -> None:
        self.log = structlog.get_logger()

    @abstractmethod
    def on_enter(self, ctx: StepContext) -> Outcome:
        """Do this state's step; return the outcome event."""

    def fail(self, cause: FaultCause, detail: str = "") -> Outcome:
        """Shorthand for a fault outcome from this state."""
        return Outcome.failed(cause, self.path, detail)

    def run_segments(self, ctx: StepContext, segments: tuple[Segment, ...]) -> Outcome | None:
        """Move through ``segments`` in order; ``None`` when all finished, else the fault."""
        for seg in segments:
            try:
                arm = ctx.services.devices.arm(seg.role)
                result = arm.move_path(seg.path, timeout_s=ctx.remaining_s())
            except DriverTimeout as exc:
                return self.fail(FaultCause.TIMEOUT, str(exc))
            except DriverError as exc:
                return self.fail(FaultCause.DRIVER_FAULT, str(exc))
            if result.outcome is MotionOutcome.STOPPED:
                return self.fail(FaultCause.OPERATOR_STOP, result.detail or "motion stopped")
            if result.outcome is MotionOutcome.FAULT:
                return self.fail(FaultCause.DRIVER_FAULT, result.detail)
            self.log.info(
                "segment_done",
                role=seg.role,
                label=seg.path.label,
                duration_s=round(result.duration_s, 4),
            )
        return None

    def open_to_let_go(self, ctx: StepContext, gripper_role: str) -> Outcome | None:
        """Open ``gripper_role``'s jaws to the plan's opening, and always past the width
        they stand at now (``let_go_width_m``): what they hold falls free."""
        plan = ctx.run.plan
        grasp = plan.grasp if plan else None
        g = ctx.services.devices.gripper(gripper_role)
        st, fault = self.driver_call(ctx, g.status)
        if fault:
            return fault
        open_width = let_go_width_m(
            grasp.open_width_m if grasp else None,
            st.width_m,
            grasp.release_clearance_m if grasp else RELEASE_CLEARANCE_M,
        )
        _, fault = self.driver_call(ctx, lambda: g.open(open_width, ctx.remaining_s()))
        return fault

    def wait_jaws(self, ctx: StepContext) -> Outcome | None:
        """Wait for the jaws' opening a release left running (``RunState.jaws_opening``);
        what it raised is this state's fault."""
        opening, ctx.run.jaws_opening = ctx.run.jaws_opening, None
        if opening is None:
            return None
        if not opening.join(ctx.remaining_s()):
            return self.fail(FaultCause.TIMEOUT, "the jaws' last opening did not end")
        return self.opening_fault(ctx, opening)

    def opening_fault(self, ctx: StepContext, opening: JawOpening) -> Outcome | None:
        """What an ended ``opening`` raised, as this state's fault (``driver_call``'s
        mapping: ``timeout`` or ``driver_fault``); None when it raised nothing."""
        err = opening.error
        if err is None:
            return None
        _, fault = self.driver_call(ctx, lambda: reraise(err))
        return fault or self.fail(FaultCause.DRIVER_FAULT, f"gripper open: {err}")

    def driver_call(self, ctx: StepContext, fn: Callable[[], Any]) -> tuple[Any, Outcome | None]:
        """Call a driver; map its errors to ``timeout`` / ``driver_fault`` outcomes."""
        try:
            return fn(), None
        except DriverTimeout as exc:
            return None, self.fail(FaultCause.TIMEOUT, str(exc))
        except DriverError as exc:
            return None, self.fail(FaultCause.DRIVER_FAULT, str(exc))
