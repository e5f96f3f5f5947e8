"""Forward and closed-form inverse kinematics of the cell's two arms.

* ``KR270``: KUKA KR 270 R2700, ortho-parallel arm with a spherical wrist, solved with
  the OPW formulation of Brandstötter, Angerer and Hofbaur (2014): two shoulder
  branches x two elbow branches x two wrist branches, up to 8 solutions.
* ``AUBO_I5``: AUBO i5, a UR-type 6R arm (joints 2-4 parallel, no spherical wrist),
  solved in the UR Denavit-Hartenberg form: two shoulder x two wrist x two elbow
  branches, up to 8 solutions.

Geometry comes only from ``planning.robots``. Joint values are in the controller's
convention (KUKA axis signs, AUBO joint zeros); flange frames have z out of the
flange face (the ROS-Industrial ``tool0`` convention; KUKA's own $FLANGE has x out,
``T_tool0_kukaflange`` converts). Every solution inside the joint limits is returned,
including the ±2π alternatives of joints whose range spans more than one turn, ranked
by Euclidean joint distance from a reference configuration. An unreachable pose is an
``IKResult`` with ``ok=False`` and a reason; malformed input raises ``PlanningError``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from common.errors import PlanningError
from planning.robots import (
    AUBO_I5_GEOMETRY,
    AUBO_I5_LIMITS,
    KR270_R2700_LIMITS,
    KR270_R2700_OPW,
    JointLimits,
    OPWParameters,
    UR6RGeometry,
)

SE3Array = NDArray[np.float64]  # a 4x4 homogeneous transform
FloatArray = NDArray[np.float64]


class IKReason(StrEnum):
    """Why a pose has no inverse-kinematics solution (OK when it has one)."""

    OK = ""
    OUT_OF_REACH = "out_of_reach"  # no arm configuration reaches the pose
    JOINT_LIMITS = "joint_limits"  # reachable, but every solution breaks a joint limit


_TWO_PI = 2.0 * math.pi
# Below this |sin(q5)| the wrist is treated as singular: q4 (OPW) or q6 (UR) is taken
# from the reference configuration and the other wrist joint absorbs the rotation.
_WRIST_SINGULAR_SIN = 1e-9
# acos/asin arguments this far outside [-1, 1] are rounding, not unreachability.
_DOMAIN_TOL = 1e-10
# Solutions closer than this (rad, per joint) are one solution.
_DUPLICATE_TOL_RAD = 1e-9
# A candidate whose FK misses the target by more than this is dropped (guards branches
# that are algebraically valid but numerically lost near a singularity).
_VERIFY_POS_TOL_M = 1e-7
_VERIFY_ROT_TOL_RAD = 1e-7
_CHUNK = 2048

# KUKA's $FLANGE frame (x out of the flange) seen from tool0 (z out of the flange).
T_tool0_kukaflange: SE3Array = np.array(
    [[0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
T_tool0_kukaflange.setflags(write=False)


@dataclass(frozen=True)
class IKResult:
    """All inverse-kinematics solutions of one pose, best (closest to q_ref) first."""

    ok: bool
    solutions_rad: FloatArray  # (k, 6), read-only; k = 0 when not ok
    reason: IKReason  # OK when ok, else OUT_OF_REACH or JOINT_LIMITS

    @property
    def best_rad(self) -> FloatArray:
        """The solution closest to the reference; raises PlanningError when not ok."""
        if not self.ok:
            raise PlanningError(f"no IK solution: {self.reason}")
        best: FloatArray = self.solutions_rad[0]
        return best


@runtime_checkable
class RobotKinematics(Protocol):
    """What planning asks of an arm's kinematics (base -> flange, joints in rad)."""

    name: str
    limits: JointLimits
    home_rad: tuple[float, ...]

    def fk(self, q_rad: ArrayLike) -> SE3Array:
        """Flange pose in the base frame for one joint vector."""
        ...

    def fk_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Flange poses (n, 4, 4) for joint vectors (n, 6)."""
        ...

    def ik(self, T_base_flange: SE3Array, q_ref_rad: ArrayLike | None = None) -> IKResult:
        """Every in-limit joint solution reaching a flange pose."""
        ...

    def ik_batch(
        self, T_base_flange: NDArray[np.float64], q_ref_rad: ArrayLike | None = None
    ) -> list[IKResult]:
        """IK of poses (n, 4, 4); q_ref (6,) or (n, 6)."""
        ...

    def ik_tcp(
        self, T_base_tcp: SE3Array, T_flange_tcp: SE3Array, q_ref_rad: ArrayLike | None = None
    ) -> IKResult:
        """IK of a tool-centre-point pose for a tool mounted at T_flange_tcp."""
        ...

    def within_limits(self, q_rad: ArrayLike) -> NDArray[np.bool_]:
        """Whether each joint vector (..., 6) lies inside the joint limits."""
        ...

    def reachable_batch(self, T_base_flange: NDArray[np.float64]) -> NDArray[np.bool_]:
        """ik_batch(...).ok for poses (n, 4, 4), without building solution lists."""
        ...

    def link_points_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Points (n, 7, 3) along the link chain, base to flange (for link capsules)."""
        ...


# ----------------------------------------------------------------------------- helpers


def rotation_error_rad(R_a: FloatArray, R_b: FloatArray) -> FloatArray:
    """Angle of the rotation R_a^T R_b, for (..., 3, 3) stacks."""
    R = np.swapaxes(R_a, -1, -2) @ R_b
    cos = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    # arccos loses precision near 0; use the skew part for small angles.
    skew = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    angle: FloatArray = np.arctan2(sin, np.clip(cos, -1.0, 1.0))
    return angle


def invert_se3(T: FloatArray) -> FloatArray:
    """Inverse of rigid transforms (..., 4, 4)."""
    out = np.zeros_like(T)
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = R_t
    out[..., :3, 3] = -(R_t @ T[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def _rot_z(theta: FloatArray) -> FloatArray:
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros((*theta.shape, 3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    R[..., 2, 2] = 1.0
    return R


def _rot_y(theta: FloatArray) -> FloatArray:
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros((*theta.shape, 3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    R[..., 1, 1] = 1.0
    return R


def _wrap(theta: FloatArray) -> FloatArray:
    return np.asarray((theta + math.pi) % _TWO_PI - math.pi, dtype=np.float64)


def _checked_poses(T: ArrayLike) -> FloatArray:
    T_arr = np.asarray(T, dtype=np.float64)
    if T_arr.ndim == 2:
        T_arr = T_arr[None]
    if T_arr.ndim != 3 or T_arr.shape[1:] != (4, 4):
        raise PlanningError(f"poses must have shape (4, 4) or (n, 4, 4), got {T_arr.shape}")
    if not np.all(np.isfinite(T_arr)):
        raise PlanningError("poses contain non-finite values")
    R = T_arr[:, :3, :3]
    ortho = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    if np.any(ortho > 1e-6) or np.any(det < 0.0):
        raise PlanningError("pose rotation is not a proper orthonormal matrix (tol 1e-6)")
    sloppy = ortho > 1e-12
    if np.any(sloppy):
        # Project slightly non-orthonormal rotations (float32 sources, long products) onto
        # SO(3), so that the solver's own 1e-7 verification is not fooled by the input.
        T_arr = T_arr.copy()
        U, _, Vt = np.linalg.svd(T_arr[sloppy, :3, :3])
        T_arr[sloppy, :3, :3] = U @ Vt
    return T_arr


def _checked_joints(q: ArrayLike, dof: int) -> FloatArray:
    q_arr = np.asarray(q, dtype=np.float64)
    if q_arr.ndim == 1:
        q_arr = q_arr[None]
    if q_arr.ndim != 2 or q_arr.shape[1] != dof:
        raise PlanningError(f"joint vectors must have shape ({dof},) or (n, {dof})")
    if not np.all(np.isfinite(q_arr)):
        raise PlanningError("joint vectors contain non-finite values")
    return q_arr


# ----------------------------------------------------------------------------- base class


class _AnalyticArm(ABC):
    """Shared IK plumbing: joint mapping, limit wrapping, verification, ranking."""

    name: str
    limits: JointLimits
    home_rad: tuple[float, ...]

    def __init__(
        self,
        name: str,
        limits: JointLimits,
        home_rad: tuple[float, ...],
        signs: tuple[int, ...],
        offsets_rad: tuple[float, ...],
    ) -> None:
        self.name = name
        self.limits = limits
        self.home_rad = home_rad
        self._signs = np.asarray(signs, dtype=np.float64)
        self._offsets = np.asarray(offsets_rad, dtype=np.float64)
        self._lower = np.asarray(limits.lower_rad, dtype=np.float64)
        self._upper = np.asarray(limits.upper_rad, dtype=np.float64)
        # Joints spanning more than one turn get their +2πk alternatives enumerated.
        spans = self._upper - self._lower
        turns = [max(1, math.ceil(float(s) / _TWO_PI)) for s in spans]
        grids = np.meshgrid(*[np.arange(t) for t in turns], indexing="ij")
        self._turns = np.stack([g.ravel() for g in grids], axis=-1).astype(np.float64)

    # -- model hooks
    @abstractmethod
    def _fk_model(self, theta: FloatArray) -> FloatArray:
        """Flange poses (n, 4, 4) for model angles (n, 6)."""

    @abstractmethod
    def _ik_model(self, T: FloatArray, theta_ref: FloatArray) -> FloatArray:
        """Candidates (n, 8, 6) in model angles, NaN rows where a branch has no solution."""

    @abstractmethod
    def _points_model(self, theta: FloatArray) -> FloatArray:
        """Link chain points (n, 7, 3) for model angles (n, 6)."""

    def link_points_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Points (n, 7, 3) along the link chain, base to flange; consecutive pairs are links."""
        q = _checked_joints(q_rad, 6)
        return self._points_model(q * self._signs + self._offsets)

    # -- public API
    def fk(self, q_rad: ArrayLike) -> SE3Array:
        """Flange pose in the base frame for one joint vector (6,)."""
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (6,):
            raise PlanningError(f"{self.name}: fk expects shape (6,), got {q.shape}")
        T: SE3Array = self.fk_batch(q[None])[0]
        return T

    def fk_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Flange poses (n, 4, 4) for joint vectors (n, 6)."""
        q = _checked_joints(q_rad, 6)
        return self._fk_model(q * self._signs + self._offsets)

    def within_limits(self, q_rad: ArrayLike) -> NDArray[np.bool_]:
        """Whether each joint vector (..., 6) lies inside the joint limits."""
        q = np.asarray(q_rad, dtype=np.float64)
        inside: NDArray[np.bool_] = np.all((q >= self._lower) & (q <= self._upper), axis=-1)
        return inside

    def ik(self, T_base_flange: SE3Array, q_ref_rad: ArrayLike | None = None) -> IKResult:
        """Every in-limit joint solution reaching a flange pose, closest to q_ref first."""
        T = np.asarray(T_base_flange, dtype=np.float64)
        if T.shape != (4, 4):
            raise PlanningError(f"{self.name}: ik expects a (4, 4) pose, got {T.shape}")
        return self.ik_batch(T[None], q_ref_rad)[0]

    def ik_tcp(
        self, T_base_tcp: SE3Array, T_flange_tcp: SE3Array, q_ref_rad: ArrayLike | None = None
    ) -> IKResult:
        """IK of a tool-centre-point pose for a tool mounted at T_flange_tcp."""
        T_ft = _checked_poses(T_flange_tcp)[0]
        T_bt = np.asarray(T_base_tcp, dtype=np.float64)
        return self.ik(T_bt @ invert_se3(T_ft), q_ref_rad)

    def ik_batch(
        self, T_base_flange: NDArray[np.float64], q_ref_rad: ArrayLike | None = None
    ) -> list[IKResult]:
        """IK of poses (n, 4, 4); q_ref is (6,), (n, 6) or None (the home configuration)."""
        T = _checked_poses(T_base_flange)
        n = T.shape[0]
        q_ref = np.asarray(self.home_rad if q_ref_rad is None else q_ref_rad, dtype=np.float64)
        if q_ref.shape == (6,):
            q_ref = np.broadcast_to(q_ref, (n, 6))
        q_ref = _checked_joints(q_ref, 6)
        if q_ref.shape[0] != n:
            raise PlanningError(f"{self.name}: q_ref must be (6,) or ({n}, 6)")
        results: list[IKResult] = []
        for start in range(0, n, _CHUNK):
            sl = slice(start, start + _CHUNK)
            results.extend(self._solve_chunk(T[sl], q_ref[sl]))
        return results

    def reachable_batch(self, T_base_flange: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether each pose (n, 4, 4) has an in-limit solution; ik_batch(...).ok without
        building the solution lists (for screening many poses, e.g. in an optimiser)."""
        T = _checked_poses(T_base_flange)
        q_ref = np.broadcast_to(np.asarray(self.home_rad, dtype=np.float64), (len(T), 6))
        out = np.zeros(len(T), dtype=bool)
        for start in range(0, len(T), _CHUNK):
            sl = slice(start, start + _CHUNK)
            _, in_lim, _ = self._candidates(T[sl], q_ref[sl])
            out[sl] = in_lim.reshape(len(in_lim), -1).any(axis=1)
        return out

    # -- internals
    def _candidates(
        self, T: FloatArray, q_ref: FloatArray
    ) -> tuple[FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
        """All joint representatives (n, m, t, 6), which are valid, which poses had an arm."""
        theta_ref = q_ref * self._signs + self._offsets
        theta = self._ik_model(T, theta_ref)  # (n, 8, 6)
        n, m = theta.shape[:2]
        arm_ok = np.all(np.isfinite(theta), axis=-1)
        theta_safe = np.where(arm_ok[..., None], theta, 0.0)
        # Drop branches whose FK misses the target (numerical loss near singularities).
        T_chk = self._fk_model(theta_safe.reshape(-1, 6)).reshape(n, m, 4, 4)
        pos_err = np.linalg.norm(T_chk[..., :3, 3] - T[:, None, :3, 3], axis=-1)
        rot_err = rotation_error_rad(T_chk[..., :3, :3], T[:, None, :3, :3])
        arm_ok &= (pos_err < _VERIFY_POS_TOL_M) & (rot_err < _VERIFY_ROT_TOL_RAD)
        # Controller joint values, lowest representative at or above the lower limit.
        q = (_wrap(theta_safe) - self._offsets) * self._signs
        q0 = self._lower + np.mod(q - self._lower, _TWO_PI)
        q_all = q0[:, :, None, :] + _TWO_PI * self._turns[None, None]  # (n, m, t, 6)
        in_lim = np.all(q_all <= self._upper + 1e-12, axis=-1) & arm_ok[..., None]
        return q_all, in_lim, arm_ok.any(axis=1)

    def _solve_chunk(self, T: FloatArray, q_ref: FloatArray) -> list[IKResult]:
        q_all, in_lim, any_arm = self._candidates(T, q_ref)
        n = len(q_all)
        dist = np.linalg.norm(q_all - q_ref[:, None, None, :], axis=-1)
        dist = np.where(in_lim, dist, np.inf).reshape(n, -1)
        q_flat = q_all.reshape(n, -1, 6)
        order = np.argsort(dist, axis=1, kind="stable")
        counts = in_lim.reshape(n, -1).sum(axis=1)
        out: list[IKResult] = []
        for i in range(n):
            k = int(counts[i])
            if k == 0:
                reason = IKReason.JOINT_LIMITS if any_arm[i] else IKReason.OUT_OF_REACH
                out.append(_fail(reason))
                continue
            sols = q_flat[i, order[i, :k]]
            if k > 1:
                sols = _dedupe(sols)
            sols.setflags(write=False)
            out.append(IKResult(ok=True, solutions_rad=sols, reason=IKReason.OK))
        return out


def _fail(reason: IKReason) -> IKResult:
    empty = np.zeros((0, 6))
    empty.setflags(write=False)
    return IKResult(ok=False, solutions_rad=empty, reason=reason)


def _dedupe(sols: FloatArray) -> FloatArray:
    diff = np.abs(sols[:, None, :] - sols[None, :, :]).max(axis=-1)
    same_earlier = np.triu(diff < _DUPLICATE_TOL_RAD, k=1).any(axis=0)
    return np.ascontiguousarray(sols[~same_earlier])


def _safe_acos(x: FloatArray) -> FloatArray:
    """arccos with rounding tolerance; NaN where |x| > 1 + tol."""
    bad = np.abs(x) > 1.0 + _DOMAIN_TOL
    return np.where(bad, np.nan, np.arccos(np.clip(x, -1.0, 1.0)))


# ----------------------------------------------------------------------------- KUKA (OPW)


class OPWKinematics(_AnalyticArm):
    """Ortho-parallel arm with spherical wrist (Brandstötter et al. 2014)."""

    def __init__(
        self, name: str, params: OPWParameters, limits: JointLimits, home_rad: tuple[float, ...]
    ) -> None:
        super().__init__(name, limits, home_rad, params.joint_signs, params.joint_offsets_rad)
        self.params = params
        p = params
        self._k = math.hypot(p.a2_m, p.c3_m)
        self._psi3 = math.atan2(p.a2_m, p.c3_m)

    def _wrist_centre(self, t: FloatArray) -> FloatArray:
        p = self.params
        t1, t2, t3 = t[..., 0], t[..., 1], t[..., 2]
        cx1 = p.c2_m * np.sin(t2) + self._k * np.sin(t2 + t3 + self._psi3) + p.a1_m
        cz1 = p.c2_m * np.cos(t2) + self._k * np.cos(t2 + t3 + self._psi3)
        c1, s1 = np.cos(t1), np.sin(t1)
        return np.stack([cx1 * c1 - p.b_m * s1, cx1 * s1 + p.b_m * c1, cz1 + p.c1_m], axis=-1)

    def _fk_model(self, theta: FloatArray) -> FloatArray:
        R_0c = _rot_z(theta[..., 0]) @ _rot_y(theta[..., 1] + theta[..., 2])
        R_ce = _rot_z(theta[..., 3]) @ _rot_y(theta[..., 4]) @ _rot_z(theta[..., 5])
        R = R_0c @ R_ce
        T = np.zeros((*theta.shape[:-1], 4, 4))
        T[..., :3, :3] = R
        T[..., :3, 3] = self._wrist_centre(theta) + self.params.c4_m * R[..., :, 2]
        T[..., 3, 3] = 1.0
        return T

    def _points_model(self, theta: FloatArray) -> FloatArray:
        """Base, A1 top, A2, A3, forearm offset, wrist centre, flange."""
        p = self.params
        n = theta.shape[0]
        R1 = _rot_z(theta[:, 0])
        R_0c = R1 @ _rot_y(theta[:, 1] + theta[:, 2])
        pts = np.zeros((n, 7, 3))
        pts[:, 1, 2] = p.c1_m
        pts[:, 2] = pts[:, 1] + R1 @ np.array([p.a1_m, p.b_m, 0.0])
        upper = np.stack([np.sin(theta[:, 1]), np.zeros(n), np.cos(theta[:, 1])], axis=-1)
        pts[:, 3] = pts[:, 2] + p.c2_m * (R1 @ upper[:, :, None])[..., 0]
        pts[:, 4] = pts[:, 3] + p.a2_m * R_0c[:, :, 0]
        pts[:, 5] = pts[:, 4] + p.c3_m * R_0c[:, :, 2]
        pts[:, 6] = self._fk_model(theta)[:, :3, 3]
        return pts

    def _ik_model(self, T: FloatArray, theta_ref: FloatArray) -> FloatArray:
        # Branch axes are broadcast: shoulder (n, 2), elbow (n, 2, 2), wrist (n, 2, 2, 2).
        p = self.params
        n = T.shape[0]
        R = T[:, :3, :3]
        C = T[:, :3, 3] - p.c4_m * R[:, :, 2]
        rho2 = C[:, 0] ** 2 + C[:, 1] ** 2 - p.b_m**2
        rho = np.sqrt(np.where(rho2 >= 0.0, rho2, np.nan))
        cx1 = np.stack([rho, -rho], axis=1)  # (n, 2)
        t1 = np.arctan2(C[:, 1], C[:, 0])[:, None] - np.arctan2(p.b_m, cx1)
        dx = cx1 - p.a1_m
        dz = (C[:, 2] - p.c1_m)[:, None]
        cos_e = (dx**2 + dz**2 - p.c2_m**2 - self._k**2) / (2.0 * p.c2_m * self._k)
        e = _safe_acos(cos_e)  # θ3 + ψ3
        e_s = np.stack([e, -e], axis=2)  # (n, 2, 2)
        t3 = e_s - self._psi3
        t2 = np.arctan2(dx, dz)[:, :, None] - np.arctan2(
            self._k * np.sin(e_s), p.c2_m + self._k * np.cos(e_s)
        )
        t1b = np.broadcast_to(t1[:, :, None], t3.shape)
        R_0c = _rot_z(t1b) @ _rot_y(t2 + t3)
        R_ce = np.swapaxes(R_0c, -1, -2) @ R[:, None, None]
        (t4a, t5a, t6a), (t4b, t5b, t6b) = self._wrist(R_ce, theta_ref[:, 3, None, None])
        shape = (*t3.shape, 2)
        arm = [np.broadcast_to(v[..., None], shape) for v in (t1b, t2, t3)]
        wrist = [np.stack(pair, axis=-1) for pair in ((t4a, t4b), (t5a, t5b), (t6a, t6b))]
        return np.stack([*arm, *wrist], axis=-1).reshape(n, 8, 6)

    @staticmethod
    def _wrist(
        R_ce: FloatArray, t4_ref: FloatArray
    ) -> tuple[tuple[FloatArray, FloatArray, FloatArray], ...]:
        """Both z-y-z decompositions of the wrist rotation; singular: q4 from the reference."""
        s5 = np.hypot(R_ce[..., 0, 2], R_ce[..., 1, 2])
        c5 = R_ce[..., 2, 2]
        t4 = np.arctan2(R_ce[..., 1, 2], R_ce[..., 0, 2])
        t5 = np.arctan2(s5, c5)
        t6 = np.arctan2(R_ce[..., 2, 1], -R_ce[..., 2, 0])
        singular = s5 < _WRIST_SINGULAR_SIN
        if np.any(singular):
            up = c5 > 0.0
            # c5 > 0: R = Rz(θ4 + θ6); c5 < 0: R = Ry(π) Rz(θ6 - θ4).
            phi_up = np.arctan2(R_ce[..., 1, 0], R_ce[..., 0, 0])
            phi_dn = np.arctan2(R_ce[..., 1, 0], R_ce[..., 1, 1])
            t4 = np.where(singular, t4_ref, t4)
            t5 = np.where(singular, np.where(up, 0.0, math.pi), t5)
            t6 = np.where(singular, np.where(up, phi_up - t4_ref, phi_dn + t4_ref), t6)
        return ((t4, t5, t6), (t4 + math.pi, -t5, t6 + math.pi))


# ----------------------------------------------------------------------------- AUBO (UR-type)


class UR6RKinematics(_AnalyticArm):
    """UR-type 6R arm in standard DH form, alpha = (π/2, 0, 0, π/2, -π/2, 0).

    The AUBO i5 joint origins of ``UR6RGeometry`` map to DH as d1 = shoulder height,
    a2, a3 = upper arm and forearm, d4 = shoulder offset (lateral, along the joint-2
    axis), d5 = wrist-1 offset, d6 = wrist-2 offset; DH angles are
    θ = (q1, q2 + π/2, -q3, q4 + π/2, q5, q6 + π), base and flange frames coincide
    with the vendor URDF's ``base_link`` and ``wrist3_Link``.
    """

    _ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)

    def __init__(
        self, name: str, geometry: UR6RGeometry, limits: JointLimits, home_rad: tuple[float, ...]
    ) -> None:
        super().__init__(
            name,
            limits,
            home_rad,
            signs=(1, 1, -1, 1, 1, 1),
            offsets_rad=(0.0, math.pi / 2, 0.0, math.pi / 2, 0.0, math.pi),
        )
        g = geometry
        self.geometry = g
        self._d = (g.d1_m, 0.0, 0.0, g.shoulder_offset_m, g.d4_m, g.d5_m)
        self._a = (0.0, g.a2_m, g.a3_m, 0.0, 0.0, 0.0)

    def _dh(self, j: int, theta: FloatArray) -> FloatArray:
        ct, st = np.cos(theta), np.sin(theta)
        ca, sa = math.cos(self._ALPHA[j]), math.sin(self._ALPHA[j])
        A = np.zeros((*theta.shape, 4, 4))
        A[..., 0, 0], A[..., 0, 1], A[..., 0, 2] = ct, -st * ca, st * sa
        A[..., 1, 0], A[..., 1, 1], A[..., 1, 2] = st, ct * ca, -ct * sa
        A[..., 2, 1], A[..., 2, 2] = sa, ca
        A[..., 0, 3], A[..., 1, 3], A[..., 2, 3] = self._a[j] * ct, self._a[j] * st, self._d[j]
        A[..., 3, 3] = 1.0
        return A

    def _fk_model(self, theta: FloatArray) -> FloatArray:
        T = self._dh(0, theta[..., 0])
        for j in range(1, 6):
            T = T @ self._dh(j, theta[..., j])
        return T

    def link_frames_batch(self, q_rad: NDArray[np.float64]) -> FloatArray:
        """Each moving link's frame (n, 6, 4, 4) in the base: the DH frame after joint i,
        which link i turns with (its mass and centre of mass are fixed in it); the last
        is the flange's (``fk_batch``)."""
        theta = _checked_joints(q_rad, 6) * self._signs + self._offsets
        out = np.empty((theta.shape[0], 6, 4, 4))
        T = np.tile(np.eye(4), (theta.shape[0], 1, 1))
        for j in range(6):
            T = T @ self._dh(j, theta[:, j])
            out[:, j] = T
        return out

    def _points_model(self, theta: FloatArray) -> FloatArray:
        """Base, shoulder (on axis 1), J2, J3, J4 (lateral offset applied), wrist 2, flange."""
        n = theta.shape[0]
        pts = np.zeros((n, 7, 3))
        T = np.tile(np.eye(4), (n, 1, 1))
        origins = []
        for j in range(6):
            T = T @ self._dh(j, theta[:, j])
            origins.append(T[:, :3, 3])
            if j == 0:
                lateral = self._d[3] * T[:, :3, 2]  # d4 along the parallel axes 2-4
        pts[:, 1] = origins[0]
        pts[:, 2] = origins[0] + lateral
        pts[:, 3] = origins[1] + lateral
        pts[:, 4] = origins[3]
        pts[:, 5] = origins[4]
        pts[:, 6] = origins[5]
        return pts

    def _ik_model(self, T: FloatArray, theta_ref: FloatArray) -> FloatArray:
        # Branch axes are broadcast: shoulder (n, 2), wrist (n, 2, 2), elbow (n, 2, 2, 2).
        d4, d6 = self._d[3], self._d[5]
        a2, a3 = self._a[1], self._a[2]
        n = T.shape[0]
        x6, y6, z6 = T[:, None, :3, 0], T[:, None, :3, 1], T[:, None, :3, 2]
        p05 = T[:, :3, 3] - d6 * T[:, :3, 2]
        r = np.hypot(p05[:, 0], p05[:, 1])
        ratio = d4 / np.where(r > 0.0, r, np.nan)
        base = np.arctan2(p05[:, 1], p05[:, 0])
        asin = np.where(np.abs(ratio) > 1.0 + _DOMAIN_TOL, np.nan, np.arcsin(np.clip(ratio, -1, 1)))
        t1 = np.stack([base + asin, base + math.pi - asin], axis=1)  # (n, 2)
        z1 = np.stack([np.sin(t1), -np.cos(t1), np.zeros_like(t1)], axis=-1)  # (n, 2, 3)
        t5a = _safe_acos(np.sum(z6 * z1, axis=-1))
        t5 = np.stack([t5a, -t5a], axis=2)  # (n, 2, 2)
        s5 = np.sin(t5)
        xz = np.sum(x6 * z1, axis=-1)[:, :, None]
        yz = np.sum(y6 * z1, axis=-1)[:, :, None]
        sgn = np.where(s5 >= 0.0, 1.0, -1.0)
        t6 = np.arctan2(-yz * sgn, xz * sgn)
        t6 = np.where(np.abs(s5) < _WRIST_SINGULAR_SIN, theta_ref[:, 5, None, None], t6)
        t1b = np.broadcast_to(t1[:, :, None], t5.shape)
        bad = ~np.isfinite(t1b + t5)
        t1s, t5s, t6s = (np.nan_to_num(v) for v in (t1b, t5, t6))
        T14 = (
            invert_se3(self._dh(0, t1s))
            @ T[:, None, None]
            @ invert_se3(self._dh(5, t6s))
            @ invert_se3(self._dh(4, t5s))
        )  # (n, 2, 2, 4, 4)
        px, py = T14[..., 0, 3, None], T14[..., 1, 3, None]
        phi = np.arctan2(T14[..., 1, 0], T14[..., 0, 0])[..., None]
        t3a = _safe_acos((px**2 + py**2 - a2**2 - a3**2) / (2.0 * a2 * a3))
        t3 = np.concatenate([t3a, -t3a], axis=-1)  # (n, 2, 2, 2)
        t2 = np.arctan2(py, px) - np.arctan2(a3 * np.sin(t3), a2 + a3 * np.cos(t3))
        t4 = phi - t2 - t3
        shape = t3.shape
        sol = np.stack(
            [np.broadcast_to(v[..., None], shape) for v in (t1s, t5s, t6s)], axis=0
        )  # (3, n, 2, 2, 2)
        out = np.stack([sol[0], t2, t3, t4, sol[1], sol[2]], axis=-1)
        out[np.broadcast_to(bad[..., None], shape)] = np.nan
        return out.reshape(n, 8, 6)


def _deg(values: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(math.radians(v) for v in values)


KR270: RobotKinematics = OPWKinematics(
    "kr270_r2700",
    KR270_R2700_OPW,
    KR270_R2700_LIMITS,
    home_rad=_deg((0.0, -90.0, 90.0, 0.0, 90.0, 0.0)),
)
AUBO_I5: RobotKinematics = UR6RKinematics(
    "aubo_i5",
    AUBO_I5_GEOMETRY,
    AUBO_I5_LIMITS,
    home_rad=(0.0, 0.0, math.pi / 2, 0.0, math.pi / 2, 0.0),
)
