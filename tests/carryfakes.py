"""Fakes for the carry's states (``tests/states``): an arm whose moves take a while,
jaws that may lose their tool, a job book and a planner that say what was asked."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.base import GripperStatus, GripResult, JointPath, MotionOutcome, MotionResult
from states.faults import Fault, fault_text
from states.services import JobInfo, JobStatus

Q_LIFT = (0.0,) * 6
Q_BIN = (1.0,) * 6


class _Arm:
    """Takes ``move_s`` per move (stoppable); its joints are where the move is heading
    after half of it."""

    name = "arm"

    def __init__(self, move_s: float) -> None:
        self.move_s = move_s
        self.q = Q_LIFT
        self.started_mono_s: float | None = None
        self.stopped = threading.Event()

    def move_path(self, path: JointPath, timeout_s: float) -> MotionResult:
        self.started_mono_s = time.monotonic()
        if self.stopped.wait(self.move_s / 2):
            return MotionResult(MotionOutcome.STOPPED, self.q, self.move_s / 2, "stop_now")
        self.q = path.waypoints_rad[-1]
        if self.stopped.wait(self.move_s / 2):
            return MotionResult(MotionOutcome.STOPPED, self.q, self.move_s, "stop_now")
        return MotionResult(MotionOutcome.FINISHED, self.q, self.move_s, "")

    def stop_now(self) -> None:
        self.stopped.set()

    def joint_positions_rad(self) -> np.ndarray:
        return np.asarray(self.q, dtype=np.float64)


class _Jaws:
    """Holds until ``lose_after_s`` into the move (never when ``None``)."""

    def __init__(self, arm: _Arm, lose_after_s: float | None) -> None:
        self.arm, self.lose_after_s = arm, lose_after_s
        self.holding = True
        self.reads = 0
        # Once the tool is gone: whether the jaws still report contact (a tool wedged
        # between the pads, or pinched at a corner as it slid out), closed to 12 mm.
        self.contact_when_lost = False

    def status(self) -> GripperStatus:
        self.reads += 1
        t0 = self.arm.started_mono_s
        if (self.lose_after_s is not None and t0 is not None
                and time.monotonic() - t0 >= self.lose_after_s):  # fmt: skip
            self.holding = False
        if not self.holding and self.contact_when_lost:
            return GripperStatus(True, True, 0.012)
        return GripperStatus(True, self.holding, 0.03 if self.holding else 0.0)

    def open(self, width_m: float, timeout_s: float) -> GripResult:
        self.holding = False
        return GripResult(False, width_m, 0.0)


class _Jobs:
    def __init__(self) -> None:
        self.calls: list[tuple[str, int]] = []
        self.notes: dict[int, str] = {}

    def begin_release(self, job_id: int) -> None:
        self.calls.append(("begin_release", job_id))

    def finish(self, job_id: int, status: JobStatus, *_: Any) -> None:
        self.calls.append((f"finish {status.value}", job_id))

    def complete_release(self, job_id: int, note: str) -> None:
        self.calls.append(("complete_release", job_id))

    def requeue(self, job_id: int, fault: Fault | str) -> None:
        self.calls.append(("requeue", job_id))
        self.notes[job_id] = fault if isinstance(fault, str) else fault_text(fault)

    def relabel(self, job_id: int, label: str, note: str) -> JobInfo:
        self.calls.append((f"relabel {label}", job_id))
        self.notes[job_id] = note
        return JobInfo(job_id, label, "obj1", 0, {})


class _Planner:
    def __init__(self) -> None:
        self.asked: list[tuple[str, tuple[float, ...]]] = []
        self.speeds: list[tuple[float, ...] | None] = []
        self.footprints: list[tuple[Any, tuple[Any, ...]]] = []  # the held tool's, per ask

    def drops_into(
        self,
        label: str,
        role: str,
        q_rad: tuple[float, ...],
        qd_rad_s: tuple[float, ...] | None = None,
        centre_tcp_m: tuple[float, float, float] | None = None,
        ends_tcp_m: Sequence[tuple[float, float, float]] = (),
    ) -> bool:
        self.asked.append((label, q_rad))
        self.speeds.append(qd_rad_s)
        self.footprints.append((centre_tcp_m, tuple(ends_tcp_m)))
        return q_rad == Q_BIN and label == "wrench"
