"""Reading the arm's joint torques at rest: what ``Work_Transfer_Release`` weighs each
release with, ``Grasp_Lift`` each lifted tool, and ``SelfCheck`` the empty arm."""

from __future__ import annotations

import time

from common.errors import DriverError
from drivers.base import Arm, JointTorqueSensing, as_q_tuple

NOT_AT_REST = "the arm did not come to rest"

# Weighing a release (``Services.load_check``): the joint torques are read this many
# times (their mean) with the arm at rest over the bin before the jaws open, and again
# once the tool has been let go and has had this long to fall clear of the fingers. At
# rest means two such means LOAD_POLL_S apart agree to LOAD_SETTLED_NM on every joint,
# within LOAD_SETTLE_MAX_S: as a carry ends the arm still settles (dev scene 32001: the
# first read was up to 2.8 N m off on the base joint, and the weighings left 1-2 N m
# unexplained; settled, 0.03-0.08 N m, each tool within 0.03 kg of its class). The arm
# must stand where it stood (to LOAD_SAME_POSE_RAD, per joint) and one load must explain
# the change to LOAD_RESIDUAL_MAX_NM rms, else the weighing says nothing.
LOAD_READS = 4
LOAD_POLL_S = 0.01
LOAD_SETTLED_NM = 0.25
LOAD_SETTLE_MAX_S = 0.25
LOAD_FALL_S = 0.06
LOAD_SAME_POSE_RAD = 1e-3
LOAD_RESIDUAL_MAX_NM = 0.5
# A weighing that would act (send a tool to another bin, set it down) is read again this
# long after the first and acted on only when the two agree: under load one reading "at
# rest" was 0.58 kg short (a drill weighed a hammer at its lift; CI's sim test).
LOAD_CONFIRM_S = 0.15


def mean_torques(arm: Arm) -> tuple[float, ...]:
    assert isinstance(arm, JointTorqueSensing)
    reads = [arm.joint_torques_nm() for _ in range(LOAD_READS)]
    return tuple(float(sum(col) / len(col)) for col in zip(*reads, strict=True))


def settled_torques(arm: Arm) -> tuple[float, ...] | None:
    """The arm's torques once two means in a row agree (``LOAD_SETTLED_NM``); None when
    they have not within ``LOAD_SETTLE_MAX_S``."""
    end = time.monotonic() + LOAD_SETTLE_MAX_S
    last = mean_torques(arm)
    while True:
        time.sleep(LOAD_POLL_S)
        now = mean_torques(arm)
        if max(abs(a - b) for a, b in zip(now, last, strict=True)) <= LOAD_SETTLED_NM:
            return now
        if time.monotonic() >= end:
            return None
        last = now


def at_rest(arm: Arm) -> tuple[tuple[float, ...], tuple[float, ...]] | str:
    """The arm's joints and its torques once at rest (``settled_torques``), or why not:
    a read failed, or it did not come to rest (the caller logs it its way)."""
    try:
        torques = settled_torques(arm)
        q = as_q_tuple(arm.joint_positions_rad())
    except DriverError as exc:
        return str(exc)
    if torques is None:
        return NOT_AT_REST
    return q, torques
