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

Weighing a load at a pose where the arm was never read empty needs what the empty arm
holds there: ``GravityModel``. The arm's weight pulls each link ``i`` at its centre of
mass ``p_i + R_i c_i`` (its frame's origin and rotation, the centre fixed in the link),
so the potential ``U = g sum_i (m_i p_i,z + (R_i m_i c_i)_z)`` is linear in each
link's ``m_i`` and first moment ``m_i c_i``, and so are the holding torques
``dU/dq`` (with an offset per joint for the current sensors' zero). ``fit_gravity``
identifies those from reads of the empty arm at rest at a few poses (least squares,
minimum norm: only the combinations the poses tell apart are kept), and says how far
a pose's torques lie outside what the poses identified (``GravityModel.unidentified``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import PlanningError
from planning.kinematics import RobotKinematics

FloatArray = NDArray[np.float64]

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


@runtime_checkable
class LinkFrames(Protocol):
    """An arm that gives each moving link's frame (``UR6RKinematics``)."""

    def link_frames_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Frames (n, links, 4, 4) in the base for joint vectors (n, dof)."""
        ...


def gravity_regressor(arm: LinkFrames, q_rad: ArrayLike) -> FloatArray:
    """``Y`` (dof, 4 links + dof) with ``tau = Y theta``: the holding torques at ``q_rad``
    are linear in each link's (m, m c_x, m c_y, m c_z) and a zero offset per joint. By
    central differences of the link frames' heights and third rows."""
    q = np.asarray(q_rad, dtype=np.float64)
    n = q.shape[0]
    step = np.eye(n) * _JACOBIAN_STEP_RAD * 100.0  # frames are smooth: 1e-4 rad
    F = arm.link_frames_batch(np.concatenate([q + step, q - step]))
    basis = np.stack([F[:, :, 2, 3], F[:, :, 2, 0], F[:, :, 2, 1], F[:, :, 2, 2]], axis=-1)
    basis = basis.reshape(2 * n, -1)
    Y = GRAVITY_M_S2 * (basis[:n] - basis[n:]) / (2.0 * step[0, 0])
    return np.concatenate([Y, np.eye(n)], axis=1)


@dataclass(frozen=True)
class GravityModel:
    """The empty arm's holding torques, identified from reads at rest (``fit_gravity``)."""

    theta: tuple[float, ...]  # minimum-norm parameters of ``gravity_regressor``
    row_space: tuple[tuple[float, ...], ...]  # what the poses identified (orthonormal)
    rms_nm: float  # the fit's residual over its own reads
    poses: int

    def as_dict(self) -> dict[str, object]:
        """Plain data (JSON) for ``from_dict``."""
        return {"theta": list(self.theta), "row_space": [list(r) for r in self.row_space],
                "rms_nm": self.rms_nm, "poses": self.poses}  # fmt: skip

    @staticmethod
    def from_dict(data: object) -> GravityModel:
        """A model ``as_dict`` wrote; ``PlanningError`` saying what is wrong otherwise."""
        if not isinstance(data, dict):
            raise PlanningError(f"gravity model: not a stored model (a {type(data).__name__})")
        try:
            theta = np.asarray(data["theta"], dtype=np.float64)
            rows = np.asarray(data["row_space"], dtype=np.float64)
            rms, poses = float(data["rms_nm"]), int(data["poses"])
        except (KeyError, TypeError, ValueError) as exc:
            raise PlanningError(f"gravity model: not a stored model ({exc!r})") from exc
        if theta.ndim != 1 or rows.ndim != 2 or rows.shape[1] != theta.shape[0]:
            raise PlanningError(f"gravity model: parameters {theta.shape}, rows {rows.shape}")
        if not (np.isfinite(theta).all() and np.isfinite(rows).all()):
            raise PlanningError("gravity model: a parameter is not finite")
        return GravityModel(
            tuple(float(v) for v in theta), tuple(tuple(float(v) for v in r) for r in rows),
            rms, poses,
        )  # fmt: skip

    def torques_nm(self, arm: LinkFrames, q_rad: ArrayLike) -> tuple[float, ...]:
        """What the empty arm holds at ``q_rad``."""
        tau = gravity_regressor(arm, q_rad) @ np.asarray(self.theta)
        return tuple(float(v) for v in tau)

    def unidentified(self, arm: LinkFrames, q_rad: ArrayLike) -> float:
        """How much of the torques at ``q_rad`` the model cannot tell (0: all of it is in
        what the poses identified; the largest fraction of any joint's regressor row
        left outside it)."""
        Y = gravity_regressor(arm, q_rad)
        V = np.asarray(self.row_space)
        out = Y - (Y @ V.T) @ V
        norms = np.linalg.norm(Y, axis=1)
        return float(np.max(np.linalg.norm(out, axis=1) / np.maximum(norms, 1e-12)))


def fit_gravity(
    arm: LinkFrames,
    q_rad: Sequence[Sequence[float]],
    torques_nm: Sequence[Sequence[float]],
    rcond: float = 1e-6,
) -> GravityModel:
    """The gravity model that best explains empty-arm reads ``torques_nm`` at the joints
    ``q_rad`` (one row per pose). Raises ``PlanningError`` for mismatched, empty or
    non-finite reads."""
    q = np.asarray(q_rad, dtype=np.float64)
    tau = np.asarray(torques_nm, dtype=np.float64)
    if q.ndim != 2 or q.shape != tau.shape or q.shape[0] == 0:
        raise PlanningError(f"gravity fit: joints {q.shape} and torque reads {tau.shape}")
    if not (np.isfinite(q).all() and np.isfinite(tau).all()):
        raise PlanningError("gravity fit: a joint or torque read is not finite")
    A = np.concatenate([gravity_regressor(arm, row) for row in q])
    b = tau.reshape(-1)
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    keep = s > rcond * s[0]
    theta, *_ = np.linalg.lstsq(A, b, rcond=rcond)
    rms = float(np.sqrt(np.mean((A @ theta - b) ** 2)))
    return GravityModel(
        tuple(float(v) for v in theta),
        tuple(tuple(float(v) for v in row) for row in Vt[keep]),
        rms,
        int(q.shape[0]),
    )
