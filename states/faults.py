"""Fault causes, recovery actions, and which causes each state can raise.

Paper 001 reports failures as perception interference, coordinate drift, dynamic
slippage and other; ``failure_category`` maps our causes onto those.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class FaultCause(enum.Enum):
    """Why a state could not finish its step."""

    PERCEPTION_MISS = "perception_miss"
    COORDINATE_DRIFT = "coordinate_drift"
    SLIP = "slip"
    COLLISION_RISK = "collision_risk"
    IK_UNREACHABLE = "ik_unreachable"
    DRIVER_FAULT = "driver_fault"
    TIMEOUT = "timeout"
    OPERATOR_STOP = "operator_stop"
    ESTOP = "estop"


class RecoveryAction(enum.Enum):
    """What ``Recover`` does after halting, diagnosing, retreating, releasing, rehoming."""

    RETRY_PERCEIVE = "retry_perceive"
    REGRASP = "regrasp"
    REHOME = "rehome"
    SKIP_JOB = "skip_job"
    HALT = "halt"


# How a job whose object vanished from the bed with another's pick is closed (its note
# begins so): the book's word that the object left with that pick, not where it went.
LEFT_WITH_PICK = "left the bed with the pick of"
# A release weighed more than its tool and the tools booked with it (``Perceive``): the
# failed job booked for what no look named begins so.
UNNAMED_LOAD = "an object no look named went into the"
# A failed job's note: its tool was lost in the transfer and the next look does not
# find it (it lies elsewhere: a new job books it if it is on the bed).
LOST_IN_TRANSFER = "lost in the transfer, not seen again"
# A lift set back down because something rode on the tool (``Grasp_Lift``): its job's
# last fault says so, and the job waits while another tool can be picked.
RIDER_SET_DOWN = "something rides on it; set back down"
# A release that weighed as a tool of another class, not as its job's
# (``Work_Transfer_Release``): the job, pending again, says so until the next look
# decides whether its tool is still on the bed.
RELEASED_AS_ANOTHER = "what the jaws let go of weighed as another class"


@dataclass(frozen=True)
class Fault:
    """A fault raised by a state: the cause, the state path it came from, and a detail."""

    cause: FaultCause
    state: str
    detail: str = ""


def fault_text(f: Fault) -> str:
    """How a job records a fault: ``"<cause> in <state>[: <detail>]"``."""
    return (
        f"{f.cause.value} in {f.state}: {f.detail}" if f.detail else f"{f.cause.value} in {f.state}"
    )


def fault_origin(text: str | None) -> tuple[str, str]:
    """(cause, state) of a ``fault_text``; ``("", "")`` for other text (a note such as
    "attempt budget spent", or nothing)."""
    head = (text or "").split(": ", 1)[0]
    cause, sep, state = head.partition(" in ")
    if not sep or cause not in {c.value for c in FaultCause}:
        return "", ""
    return cause, state


def failure_category(cause: FaultCause) -> str:
    """Paper 001's failure-mode category of a fault cause."""
    if cause is FaultCause.PERCEPTION_MISS:
        return "perception_interference"
    if cause is FaultCause.COORDINATE_DRIFT:
        return "coordinate_drift"
    if cause is FaultCause.SLIP:
        return "dynamic_slippage"
    return "other"


# A device call (the jaws): it may fault, time out or be stopped by the operator.
_DEVICE = (FaultCause.DRIVER_FAULT, FaultCause.TIMEOUT, FaultCause.OPERATOR_STOP)
# A motion may also come too close to something.
_MOTION = (FaultCause.COLLISION_RISK, *_DEVICE)

# Which causes each working state can raise by itself (``estop`` can arrive anywhere).
FAULTS_BY_STATE: dict[str, tuple[FaultCause, ...]] = {
    "Init": (FaultCause.DRIVER_FAULT, FaultCause.TIMEOUT),
    "SelfCheck": _MOTION,  # it may first take an arm home (states.selfcheck)
    "Perceive": (
        FaultCause.PERCEPTION_MISS,
        FaultCause.DRIVER_FAULT,
        FaultCause.TIMEOUT,
        FaultCause.OPERATOR_STOP,
    ),
    "Plan": (
        FaultCause.IK_UNREACHABLE,
        FaultCause.COLLISION_RISK,
        FaultCause.TIMEOUT,
        FaultCause.OPERATOR_STOP,
    ),
    "Approach": (FaultCause.COORDINATE_DRIFT, *_MOTION),
    "Grasp_Open": (FaultCause.COORDINATE_DRIFT, *_MOTION),
    "Grasp_Close": _DEVICE,
    "Grasp_Verify": (
        FaultCause.COORDINATE_DRIFT,
        FaultCause.SLIP,
        FaultCause.DRIVER_FAULT,
        FaultCause.TIMEOUT,
    ),
    "Grasp_Lift": (FaultCause.SLIP, FaultCause.COORDINATE_DRIFT, *_MOTION),
    "Work_Transfer_Carry": (FaultCause.SLIP, *_MOTION),
    "Work_Transfer_Release": _DEVICE,
    "Work_Mill_Present": (FaultCause.SLIP, FaultCause.IK_UNREACHABLE, *_MOTION),
    "Work_Mill_Cut": (FaultCause.SLIP, FaultCause.COORDINATE_DRIFT, *_MOTION),
    "Work_Mill_Retract": _MOTION,
}
