"""What the arm carries, from its joint torques: the load's change at one pose.

A load hanging from the flange (the tool in the jaws, anything riding on it) pulls
with its weight ``F = (0, 0, -m g)`` at its centre of mass ``c`` (base frame, from the
flange's origin), so the joints hold it with ``tau = -J(q)^T (F, c x F)``, ``J`` the
flange's geometric Jacobian. Written out, the torques are linear in
``(m g, m g c_y, m g c_x)``:

    tau = m g J_v^T e_z + m g c_y J_w^T e_x - m g c_x J_w^T e_y

so the change of load between two reads at the same joints (before and after the jaws
let go over a bin: the arm's own weight, its friction state and any offset of the
readings cancel) is a linear least-squares fit of those three, with the centre of
mass as free as the load's pose in the jaws. The fit's residual says how well a
single point load explains the change (a read taken while the arm still moved, or
one that touched something, does not).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import PlanningError
from planning.kinematics import RobotKinematics

GRAVITY_M_S2 = 9.81
_JACOBIAN_STEP_RAD = 1e-6


@dataclass(frozen=True)
class PayloadChange:
    """The load that left (positive) or joined (negative) the flange between two reads."""

    mass_kg: float
    com_xy_m: tuple[float, float]  # its centre of mass from the flange, base frame (x, y)
    residual_nm: float  # rms of the torques the fit leaves unexplained


def flange_jacobian(robot: RobotKinematics, q_rad: ArrayLike) -> NDArray[np.float64]:
    """The flange's geometric Jacobian (6 x n, linear rows first) in the base frame, by
    central differences of the forward kinematics."""
    q = np.asarray(q_rad, dtype=np.float64)
    n = q.shape[0]
    J = np.zeros((6, n))
    for i in range(n):
        dq = np.zeros(n)
        dq[i] = _JACOBIAN_STEP_RAD
        Tp, Tm = robot.fk(q + dq), robot.fk(q - dq)
        J[:3, i] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * _JACOBIAN_STEP_RAD)
        dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * _JACOBIAN_STEP_RAD)
        W = dR @ robot.fk(q)[:3, :3].T  # skew(omega)
        J[3:, i] = (W[2, 1], W[0, 2], W[1, 0])
    return J


def payload_change(
    robot: RobotKinematics,
    q_rad: ArrayLike,
    torques_before_nm: Sequence[float],
    torques_after_nm: Sequence[float],
) -> PayloadChange:
    """The load that left the flange between two torque reads at the joints ``q_rad``.

    Raises ``PlanningError`` for reads of the wrong length or that are not finite."""
    q = np.asarray(q_rad, dtype=np.float64)
    before = np.asarray(torques_before_nm, dtype=np.float64)
    after = np.asarray(torques_after_nm, dtype=np.float64)
    if q.ndim != 1 or before.shape != q.shape or after.shape != q.shape:
        raise PlanningError(
            f"payload: {q.shape[0] if q.ndim == 1 else q.shape} joints, torque reads of "
            f"{before.shape} and {after.shape}"
        )
    if not (np.isfinite(q).all() and np.isfinite(before).all() and np.isfinite(after).all()):
        raise PlanningError("payload: a joint or torque read is not finite")
    J = flange_jacobian(robot, q)
    A = np.stack([J[2], J[3], -J[4]], axis=1)  # columns for (m g, m g c_y, m g c_x)
    d = before - after
    x, *_ = np.linalg.lstsq(A, d, rcond=None)
    residual = float(np.sqrt(np.mean((A @ x - d) ** 2)))
    weight = float(x[0])
    com = (0.0, 0.0) if abs(weight) < 1e-9 else (float(x[2] / weight), float(x[1] / weight))
    mass = weight / GRAVITY_M_S2
    return PayloadChange(mass if math.isfinite(mass) else 0.0, com, residual)
